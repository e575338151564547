/* tandemarm report: draws the page's Plotly figures and the three.js replay from the JSON
 * in #report-data (written by tandemarm.report.page). Arrays are shared: {"$a": i} stands
 * for DATA.arrays[i]. Test hooks: window.__report (plots drawn), window.__replay. */
(function () {
  'use strict';
  const DATA = JSON.parse(document.getElementById('report-data').textContent);
  const A = DATA.arrays;
  const state = { plotsTotal: DATA.figures.length, plotsDone: 0, plotsReady: false,
                  replayReady: false, errors: [], startMs: performance.now(), plotMs: [] };
  window.__report = state;

  function resolve(v) {
    if (Array.isArray(v)) return v.map(resolve);
    if (v && typeof v === 'object') {
      if (Object.prototype.hasOwnProperty.call(v, '$a')) return A[v.$a];
      const o = {};
      for (const k of Object.keys(v)) o[k] = resolve(v[k]);
      return o;
    }
    return v;
  }

  // ------------------------------------------------------------------ plots
  function drawPlots() {
    const divs = Array.from(document.querySelectorAll('div.plot'));
    let i = 0;
    function next() {
      if (i >= divs.length) { state.plotsReady = true; return; }
      const div = divs[i++];
      const f = DATA.figures[Number(div.dataset.fig)];
      const layout = resolve(f.layout);
      layout.height = f.height;
      Plotly.newPlot(div, resolve(f.traces), layout,
                     { responsive: true, displaylogo: false })
        .then(function () { state.plotsDone++; state.plotMs.push(performance.now()); setTimeout(next, 0); },
              function (err) { state.errors.push(String(err)); setTimeout(next, 0); });
    }
    next();
  }

  // ------------------------------------------------------------------ replay
  function initReplay() {
    const R = resolve(DATA.replay);
    const view = document.getElementById('rp-view');
    if (!view || !R.groups.length) { state.replayReady = true; return; }
    const T = window.THREE;
    const G = R.geometry;
    const $ = function (id) { return document.getElementById(id); };
    const selGroup = $('rp-group'), selRun = $('rp-run'), selCtrl = $('rp-ctrl');
    const btn = $('rp-play'), slider = $('rp-slider'), tlabel = $('rp-time');
    const selSpeed = $('rp-speed'), follow = $('rp-follow'), info = $('rp-info');

    const renderer = new T.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    renderer.setSize(view.clientWidth, view.clientHeight);
    view.appendChild(renderer.domElement);
    const scene = new T.Scene();
    scene.background = new T.Color(0xf7f9fc);
    const camera = new T.PerspectiveCamera(45, view.clientWidth / view.clientHeight, 0.01, 500);
    camera.position.set(0.75, 0.45, 1.05);
    const controls = new T.OrbitControls(camera, renderer.domElement);
    controls.target.set(0, 0, 0);
    scene.add(new T.HemisphereLight(0xffffff, 0x8a8f99, 2.2));
    const sun = new T.DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, 6, 2);
    scene.add(sun);

    // everything below `world` is in the earth frame NED (x north, y east, z down):
    // three.js X = x, Y = -z (up), Z = y
    const world = new T.Group();
    world.matrixAutoUpdate = false;
    world.matrix.set(1, 0, 0, 0, 0, 0, -1, 0, 0, 1, 0, 0, 0, 0, 0, 1);
    scene.add(world);
    const grid = new T.GridHelper(6, 60, 0x9aa3ad, 0xd5dae0);
    grid.rotation.x = Math.PI / 2;  // its plane x-y, normal along z (down)
    world.add(grid);
    world.add(new T.AxesHelper(0.25));

    // the vehicle, in its body frame (NED: x forward, z down)
    const vehicle = new T.Group();
    world.add(vehicle);
    const mBody = new T.MeshStandardMaterial({ color: 0x4a5a70, metalness: 0.2, roughness: 0.6 });
    const mDuct = new T.MeshStandardMaterial({ color: 0x9aa7b8, metalness: 0.3, roughness: 0.5,
                                               side: T.DoubleSide });
    const mDisc = new T.MeshStandardMaterial({ color: 0x333333, transparent: true, opacity: 0.35,
                                               side: T.DoubleSide });
    vehicle.add(new T.Mesh(new T.BoxGeometry(G.body[0], G.body[1], G.body[2]), mBody));
    const rD = G.duct_diameter / 2;
    for (const d of G.ducts) {
      const duct = new T.Mesh(new T.CylinderGeometry(rD, rD, G.duct_length, 48, 1, true), mDuct);
      duct.rotation.x = Math.PI / 2;  // cylinder axis (three's y) along z_b
      duct.position.set(d.x, 0, d.z);
      vehicle.add(duct);
      const disc = new T.Mesh(new T.CircleGeometry(G.rotor_radius, 48), mDisc);
      disc.position.set(d.x, 0, d.z);
      vehicle.add(disc);
    }
    const nose = new T.Mesh(new T.ConeGeometry(0.025, 0.07, 16), mBody);
    nose.rotation.z = -Math.PI / 2;  // points along x_b
    nose.position.set(G.body[0] / 2 + 0.03, 0, 0);
    vehicle.add(nose);

    // the arm: three links between the frame origins Σ0..Σ3, joints, gripper (earth frame)
    const up = new T.Vector3(0, 1, 0);
    const mLink = new T.MeshStandardMaterial({ color: 0xe07b00, metalness: 0.1, roughness: 0.5 });
    const mJoint = new T.MeshStandardMaterial({ color: 0x222222 });
    const links = [0, 1, 2].map(function () {
      const m = new T.Mesh(new T.CylinderGeometry(G.link_radius, G.link_radius, 1, 16), mLink);
      world.add(m);
      return m;
    });
    const joints = [0, 1, 2].map(function () {
      const m = new T.Mesh(new T.SphereGeometry(G.link_radius * 1.5, 16, 12), mJoint);
      world.add(m);
      return m;
    });
    const gripper = new T.Group();
    const gs = G.gripper_size;
    for (const s of [-1, 1]) {
      const f = new T.Mesh(new T.BoxGeometry(gs * 0.18, gs, gs * 0.4), mJoint);
      f.position.set(s * gs * 0.35, gs * 0.5, 0);
      gripper.add(f);
    }
    gripper.add(new T.Mesh(new T.BoxGeometry(gs, gs * 0.2, gs * 0.4), mJoint));
    world.add(gripper);

    let actual = null, reference = null, wind = null;
    let rec = null, frame = 0, simTime = 0, playing = false, last = null;
    const colors = R.colors || {};

    function clearPaths() {
      for (const o of [actual, reference, wind]) if (o) { world.remove(o); if (o.geometry) o.geometry.dispose(); }
      actual = reference = wind = null;
    }

    function pathGeometry(arr, stride, off, n) {
      const pos = new Float32Array(n * 3);
      for (let i = 0; i < n; i++) for (let k = 0; k < 3; k++) pos[3 * i + k] = arr[stride * i + off + k];
      const g = new T.BufferGeometry();
      g.setAttribute('position', new T.BufferAttribute(pos, 3));
      return g;
    }

    function load(r, ctrl) {
      clearPaths();
      rec = r;
      const n = rec.frames;
      // the paths are drawn over the vehicle (no depth test): never hidden by a duct
      actual = new T.Line(pathGeometry(rec.links, 12, 9, n),
                          new T.LineBasicMaterial({ color: colors[ctrl] || 0x1f77b4, depthTest: false }));
      actual.renderOrder = 2;
      world.add(actual);
      if (rec.ee_ref) {
        reference = new T.Line(pathGeometry(rec.ee_ref, 3, 0, n),
                               new T.LineDashedMaterial({ color: 0x000000, dashSize: 0.012,
                                                          gapSize: 0.008, depthTest: false }));
        reference.computeLineDistances();
        reference.renderOrder = 1;
        world.add(reference);
      }
      if (rec.wind) {
        wind = new T.ArrowHelper(new T.Vector3(1, 0, 0), new T.Vector3(), 0.1, 0x1e88e5);
        world.add(wind);
      }
      let zmax = 0;
      for (let i = 2; i < rec.links.length; i += 3) zmax = Math.max(zmax, rec.links[i]);
      grid.position.set(rec.pos[0], rec.pos[1], zmax + 0.1);
      slider.max = String(n - 1);
      const tEnd = rec.t[n - 1];
      info.textContent = (R.labels[ctrl] || ctrl) + ': ' + n + ' frames over ' + tEnd.toFixed(2) +
        ' s' + (rec.wind ? '; wind up to ' + rec.wind_max_m_s.toFixed(2) + ' m/s' : '; no wind') +
        (rec.diverged_at !== null ? '; lost control at t = ' + rec.diverged_at.toFixed(2) +
         ' s (the replay ends at the last sample in control)' : '');
      simTime = Math.min(simTime, tEnd);
      setFrame(indexOf(simTime));
    }

    function indexOf(t) {
      const ts = rec.t;
      let lo = 0, hi = rec.frames - 1;
      if (t >= ts[hi]) return hi;
      while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (ts[mid] <= t) lo = mid; else hi = mid; }
      return lo;
    }

    const tmp = [0, 1, 2, 3].map(function () { return new T.Vector3(); });
    function setFrame(i) {
      frame = i;
      const p = rec.pos, q = rec.quat, L = rec.links;
      vehicle.position.set(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
      vehicle.quaternion.set(q[4 * i], q[4 * i + 1], q[4 * i + 2], q[4 * i + 3]);
      for (let k = 0; k < 4; k++) tmp[k].set(L[12 * i + 3 * k], L[12 * i + 3 * k + 1], L[12 * i + 3 * k + 2]);
      for (let k = 0; k < 3; k++) {
        const a = tmp[k], b = tmp[k + 1];
        const dir = new T.Vector3().subVectors(b, a);
        const len = dir.length();
        links[k].position.copy(a).addScaledVector(dir, 0.5);
        links[k].scale.set(1, Math.max(len, 1e-6), 1);
        if (len > 1e-9) links[k].quaternion.setFromUnitVectors(up, dir.clone().normalize());
        joints[k].position.copy(a);
      }
      const d3 = new T.Vector3().subVectors(tmp[3], tmp[2]);
      gripper.position.copy(tmp[3]);
      if (d3.length() > 1e-9) gripper.quaternion.setFromUnitVectors(up, d3.normalize());
      actual.geometry.setDrawRange(0, i + 1);
      if (wind) {
        const w = new T.Vector3(rec.wind[3 * i], rec.wind[3 * i + 1], rec.wind[3 * i + 2]);
        const sp = w.length();
        wind.visible = sp > 1e-6;
        if (wind.visible) {
          const len = 0.1 * sp;
          w.normalize();
          wind.position.copy(vehicle.position).addScaledVector(w, -(len + 0.35));
          wind.setDirection(w);
          wind.setLength(len, Math.min(0.3 * len, 0.08), Math.min(0.15 * len, 0.04));
        }
      }
      slider.value = String(i);
      let txt = 't = ' + rec.t[i].toFixed(2) + ' s';
      if (wind && wind.visible) {
        txt += ', wind ' + Math.hypot(rec.wind[3 * i], rec.wind[3 * i + 1], rec.wind[3 * i + 2]).toFixed(2) + ' m/s';
      }
      tlabel.textContent = txt;
    }

    function setPlaying(on) {
      playing = on;
      btn.textContent = on ? '❚❚ pause' : '▶ play';
      if (on && frame >= rec.frames - 1) { simTime = rec.t[0]; setFrame(0); }
      last = null;
    }

    function fill(sel, items) {
      sel.innerHTML = '';
      items.forEach(function (it, i) { const o = document.createElement('option'); o.value = String(i); o.textContent = it; sel.appendChild(o); });
    }
    function group() { return R.groups[Number(selGroup.value)]; }
    function run() { return group().runs[Number(selRun.value)]; }
    function ctrlNames() { return Object.keys(run().controllers); }
    function onCtrl() { const c = ctrlNames()[Number(selCtrl.value)]; load(run().controllers[c], c); }
    function onRun() {
      const prev = selCtrl.options.length ? ctrlNames()[Number(selCtrl.value)] : null;
      const names = ctrlNames();
      fill(selCtrl, names.map(function (c) { return R.labels[c] || c; }));
      const j = names.indexOf(prev);
      selCtrl.value = String(j >= 0 ? j : 0);
      onCtrl();
    }
    function onGroup() { fill(selRun, group().runs.map(function (r) { return r.label; })); simTime = 0; onRun(); }
    fill(selGroup, R.groups.map(function (g) { return g.title; }));
    selGroup.addEventListener('change', onGroup);
    selRun.addEventListener('change', function () { simTime = 0; onRun(); });
    selCtrl.addEventListener('change', onCtrl);
    btn.addEventListener('click', function () { setPlaying(!playing); });
    slider.addEventListener('input', function () { const i = Number(slider.value); simTime = rec.t[i]; setFrame(i); });
    window.addEventListener('resize', function () {
      renderer.setSize(view.clientWidth, view.clientHeight);
      camera.aspect = view.clientWidth / view.clientHeight;
      camera.updateProjectionMatrix();
    });
    onGroup();

    const target = new T.Vector3();
    function tick(now) {
      requestAnimationFrame(tick);
      if (playing) {
        const dt = last === null ? 0 : (now - last) / 1000;
        const tEnd = rec.t[rec.frames - 1];
        simTime = Math.min(simTime + dt * Number(selSpeed.value), tEnd);
        setFrame(indexOf(simTime));
        if (simTime >= tEnd) setPlaying(false);
      }
      last = playing ? now : null;
      if (follow.checked) {
        scene.updateMatrixWorld();
        vehicle.getWorldPosition(target);
        camera.position.add(target.clone().sub(controls.target));
        controls.target.copy(target);
      }
      controls.update();
      renderer.render(scene, camera);
    }
    requestAnimationFrame(tick);
    window.__replay = {
      play: function () { setPlaying(true); },
      pause: function () { setPlaying(false); },
      select: function (g, r, c) {
        selGroup.value = String(g); onGroup(); selRun.value = String(r); onRun();
        selCtrl.value = String(c); onCtrl();
      },
      setVehicleVisible: function (on) { vehicle.visible = !!on; },
      canvas: renderer.domElement,
      state: function () {
        return { frame: frame, frames: rec.frames, t: rec.t[frame], slider: Number(slider.value),
                 playing: playing, reference: reference ? reference.geometry.attributes.position.count : 0,
                 wind: wind ? wind.visible : null, vehicle: [vehicle.position.x, vehicle.position.y, vehicle.position.z],
                 gripper: [gripper.position.x, gripper.position.y, gripper.position.z] };
      },
    };
    state.replayReady = true;
  }

  function start() {
    try { initReplay(); } catch (err) { state.errors.push('replay: ' + err); console.error(err); }
    drawPlots();
  }
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', start);
  else start();
})();

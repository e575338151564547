"""Simulation: fixed-step integration (`integrate`), the closed loop of blocks (`closed_loop`,
`wbc_loop`), the controllers' registry (`controllers`), the scenarios, the flight envelope
(`envelope`), metrics, targets, figures, the Markdown report and the Parquet results (`io`).
docs/architecture.md draws how they fit."""

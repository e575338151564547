"""Time integration and (later) the closed-loop simulation."""

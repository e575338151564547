"""The nonlinear plant: multibody dynamics, ducted fans, vanes, and their composition."""

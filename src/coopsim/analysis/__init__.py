"""What is computed from a finished run: metrics, plots, the kinematic-vs-dynamic comparison."""

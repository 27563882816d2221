"""Independent implementations of graspsel's methods, for cross-checks and benchmarks."""

"""mavftc tools: scenario runs, figures, sweeps, monitor, router, benchmarks. Imports sitl and companion."""

"""Graph-network dynamics: APM, PPM, two-stage and mixed-horizon prediction."""

"""wheelleg tools: the CLI, the lockstep harness, the recorder, log tools, scenarios, benchmarks.

The only package that wires `firmware`, `hal` and `plant` together.
"""

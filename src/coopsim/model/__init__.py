"""The paper's mathematics: graphs, the chained form and its transforms, references,
and the closed-form theory (limits, delay bounds). numpy, scipy and sympy only: nothing
here imports mujoco (a test checks it)."""

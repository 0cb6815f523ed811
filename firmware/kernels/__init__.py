"""Compiled kernels of the firmware's hot numerics (numba `@njit`, cached, no fastmath).

Each kernel works on arrays its caller allocated at boot and writes its results into them; none
allocates. Each has a plain numpy reference in the module it speeds up (firmware/kinematics.py,
firmware/model.py, firmware/mpc.py), and tests/firmware/kernels/ hold every kernel to its
reference on seeded random and edge inputs. `cache=True` writes the machine code next to these
sources (`__pycache__`) on the first run, so compilation happens once per installation.
"""

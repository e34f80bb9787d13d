"""Pneumatics shared by the physics and the controllers: the cylinder's parameters and chambers, the orifice flow law.

Plain floats and `math` only (numba compiles the flow law inside the plant's integrator),
nothing else of ours imported: the model a controller inverts and the plant the emulator
integrates cannot drift apart.
"""

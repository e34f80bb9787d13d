"""System tests: the emulator and the rig as separate processes over a real python-can transport."""

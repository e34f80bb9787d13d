"""Tracking controllers of Wang, Kotta & Ke (2007) and their helpers.

Pure computation: no I/O, no clock, nothing else of ours imported. The other
rooms may use the small data types of `controllers.types`.
"""

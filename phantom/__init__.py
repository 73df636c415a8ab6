"""Vein phantom geometry: vessels, background, acrylic slab and the hand tissue block, in millimetres.

Geometry only (numpy and trimesh); never imports mitsuba or torch. Importing the package is light: the
trimesh-based modules are imported where they are used.
"""

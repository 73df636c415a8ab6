"""Vein phantom geometry: vessels, background, acrylic slab and the hand tissue block, in millimetres.

Geometry only (numpy and trimesh); never imports render, sdmnet, mitsuba or torch. Importing the package is
light: the trimesh-based modules are imported where they are used. ``phantom.common`` is the project plumbing
(config machinery, CLI, atomic files, software versions) that all three packages share; it holds no geometry.
"""

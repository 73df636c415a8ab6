"""Vein phantom geometry: vessels, background, acrylic slab and the hand tissue block, in millimetres.

Geometry only (numpy and trimesh); never imports render, sdmnet, mitsuba or torch. Importing the package is
light: the trimesh-based modules are imported where they are used. The scene file's ``[phantom]`` tables are read
by ``scene_config``; ``generate`` builds a phantom from them (``vessels``, ``layout``, ``background``, ``hand``,
``heightfield``, ``relief``, ``pose``) into the ``model`` dataclasses. ``cli`` is the ``vein-factory phantom``
command, the package's only argument parsing. ``phantom.common`` is the project plumbing (config machinery, CLI
plumbing, atomic files, software versions) that all three packages share; it holds no geometry.
"""

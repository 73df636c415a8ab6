"""Rendering with Mitsuba 3 and the dataset factory.

Importing the package does not import Mitsuba: ``render.formats`` (the on-disk dataset contract: images, calib,
sample folders, manifest, KITTI codec) is numpy-only so that ``sdmnet`` can read datasets without a renderer.
It does point Dr.Jit at the libLLVM the renderer will use (``render.libllvm.export_libllvm``), because Dr.Jit
reads ``DRJIT_LIBLLVM_PATH`` once, when it is first imported, and may be imported before any render call.
"""

from render.libllvm import export_libllvm

export_libllvm()

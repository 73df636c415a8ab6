"""Rendering with Mitsuba 3 and the dataset factory; importing the package runs nothing.

Layout: ``render.formats`` is the on-disk dataset contract (images, calib, sample folders, manifest, KITTI codec),
numpy-only so that ``sdmnet`` reads datasets without a renderer; ``render.scene`` turns a phantom and a rig into a
Mitsuba scene (materials, camera model, quality presets, denoising, per-sample variation); ``render.labels`` computes
the exact disparity, depth and mask labels by ray casting and refraction; ``render.dataset`` is the factory (spec,
jobs, workers, recovery, validation, preview, statistics, KITTI export); ``render.optics`` is the optics bench
(vessel contrast against a converged reference and a photon Monte Carlo); ``render.bench`` times rendering and the
factory; ``render.cli`` holds the ``vein-factory`` commands. At the top: ``rig`` (the stereo rig), ``sample_worker``
(one sample, start to finish), ``variant`` and ``libllvm`` (the Mitsuba variant and the libLLVM Dr.Jit loads).

Importing ``render`` or ``render.formats`` imports neither Mitsuba nor Dr.Jit, starts no process and reads no
system folder. The libLLVM choice happens where Mitsuba is first imported: every module of the package calls
:func:`render.variant.set_variant` before it imports ``mitsuba`` or ``drjit``, and that exports the chosen
library as ``DRJIT_LIBLLVM_PATH`` first, because Dr.Jit reads the variable once, when it is imported.
"""

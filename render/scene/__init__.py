"""The Mitsuba scene of a sample: geometry to shapes, 850 nm materials and media, lights, cameras, and the image after.

Owns the scene builder (``build``: meshes, media, LED panels, the rig's two cameras, a deterministic load order),
the scene file's optical tables (``materials``: ``[materials]``, ``[lights]``, ``[camera_model]``), the camera
model (exposure, shot and read noise, quantisation), the quality presets of ``scenes/quality.toml`` and the
denoisers they name, and the per-sample variation of these settings with its search-range check. It may import
``phantom``, ``render.rig``, ``render.variant`` and, for that check only, ``render.labels``; never
``render.dataset``, ``render.optics``, ``render.bench`` or a CLI module.
"""

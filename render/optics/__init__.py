"""The optics bench: does a quality preset keep the 850 nm physics of a vessel (``vein-factory bench optics``)?

Owns the bench's single-vessel scene and how its profile is read (``phantom``), the measures of one vessel
(``contrast``: contrast, FWHM, edge rise), the cached converged reference (``reference``), the independent models
set beside the renders (``models``: the frosted plate's scatter from Mitsuba's BSDF, and ``photon_mc``, a numpy
photon Monte Carlo of a buried cylinder), the run itself (``bench``) and its lines, JSON and figure (``report``).
It may import ``phantom``, ``render.formats``, ``render.rig``, ``render.scene``, ``render.labels``, ``render.variant``
and ``render.sample_worker``; never ``render.dataset``, ``render.bench`` or a CLI module.
"""

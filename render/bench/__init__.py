"""Benchmarks of the renderer and the factory that print figures (``vein-factory bench render``, ``bench dataset``).

Owns the timing of one stereo pair with its PSNR and SSIM against a cached converged crop (``render``), and pairs
per minute of the factory with one and two workers against bare :func:`render.sample_worker.render_sample`
(``dataset``). It sits on top of the library: it may import ``phantom`` and every other package of ``render``
except ``render.optics`` and the CLI modules, and nothing imports it but ``render.cli``.
"""

"""The dataset factory and what works on finished datasets: many samples from one scene, reproducible, resumable.

Owns the dataset spec with its sample plan and seeds (``spec``), one sample's job (``job``: render into a
temporary folder, checksum, rename into place), where jobs run (``parallel``: this process, local workers, Ray),
the factory (``factory``) and the reopening of an interrupted folder (``recovery``), and the readers of a dataset:
``validate``, ``preview`` (contact sheet), ``stats`` (variety figures) and ``kitti_export``. It may import
``phantom``, ``render.formats``, ``render.rig``, ``render.scene``, ``render.labels`` and
``render.sample_worker``; never ``render.optics``, ``render.bench`` or a CLI module.
"""

"""Rendering with Mitsuba 3 and the dataset factory.

Importing the package does not import Mitsuba: ``render.formats`` (the on-disk dataset contract: images, calib,
sample folders, manifest, KITTI codec) is numpy-only so that ``sdmnet`` can read datasets without a renderer.
"""

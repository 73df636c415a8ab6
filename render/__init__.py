"""Rendering with Mitsuba 3 and the dataset factory.

Importing the package does not import Mitsuba: ``render.formats`` (the on-disk dataset format) is numpy-only so
that ``sdmnet`` can read datasets without a renderer.
"""

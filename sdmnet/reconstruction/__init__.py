"""From a disparity to millimetres: depth maps, point clouds and the vessels' depth error against the phantom.

:mod:`sdmnet.reconstruction.predict` turns a method's disparity of a pair (or a folder of pairs) into depth,
PLY point clouds and a vessel mask; :mod:`sdmnet.reconstruction.measure` compares the reconstructed vessel
surface of a simulated sample with the true tubes of its ``phantom.json``. It may import ``sdmnet.data`` (pairs
and readers), ``sdmnet.evaluation`` (the methods and figures), ``sdmnet.window``, ``render.formats`` and
``phantom.common``; never ``sdmnet.training`` or a CLI module.
"""

"""The exact labels of a rectified pair: disparity, depth, vessel ids and masks, from the meshes that are rendered.

Owns the labeller (``disparity``), ray casting on merged meshes (``raycast``: Embree for the hit triangle, float64
for the hit), and the refraction of camera rays through the acrylic plate (``refraction``) and the skin of the hand
(``skin_refraction``). Labels never see the renderer's noise, so this package imports neither Mitsuba nor Dr.Jit;
it may import ``phantom`` and ``render.rig``, and nothing else of ``render``.
"""

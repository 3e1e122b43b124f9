"""Environment compositing: placing a matted object into new surroundings.

Equation (1) of Zongker et al. 1999 (section 4) with box-filtered texture
look-ups through summed-area tables:

* :class:`~compositing.composite.Compositor`, :func:`~compositing.composite.composite`
  and :func:`~compositing.composite.alpha_composite` (the traditional
  baseline) in :mod:`compositing.composite`;
* :func:`~compositing.sat.summed_area_table`,
  :func:`~compositing.sat.fixed_point_table` (by strips: :func:`~compositing.sat.fixed_point_rows`),
  :func:`~compositing.sat.box_mean`,
  the exact means over fractional rectangles
  :func:`~compositing.sat.fractional_box_mean` and the whole-texel rule
  :func:`~compositing.sat.texel_bounds` in :mod:`compositing.sat`;
* :func:`~compositing.export.export_matte`, a matte as named OpenEXR layers,
  in :mod:`compositing.export`.
"""

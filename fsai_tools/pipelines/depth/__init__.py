"""Depth tiers: each returns, per box, the cone's ground position in base_link.

One module per tier (``lidar``, ``mono_bbox``, ``mono_pnp``, ``stereo``, ``mono_stereo``,
``three_tier``, ``recorded``); :mod:`registry` lists them with their Table 1 names.
"""

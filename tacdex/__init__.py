"""tacdex: tactile perception and control with simulated GelSlim sensors.

Subpackages
-----------
- :mod:`tacdex.sim`: pybullet worlds and the GelSlim sensor model (depth, shading, markers,
  stick/slip shear memory).
- :mod:`tacdex.perception`: marker tracking, contact geometry, slip state, object state.
- :mod:`tacdex.control`: contact mechanics, tactile controllers, primitives, pusher-slider MPC.
- :mod:`tacdex.datasets`: HDF5 shards, generation, offline processing, torch loader.
- :mod:`tacdex.viz`: rerun logging and matplotlib reports.

Conventions: SI units in every API (m, rad, N, s); pixel quantities say so in their name
(``markers_px``); sensor frame S has its origin at the gel-pad centre, z out of the gel,
x along image columns (u), y along image rows (v).
"""

__version__ = "0.1.0"

"""rtd core library: bag I/O, video, tables, transforms, robot model, rendering, synthesis.

Conventions (see README "Conventions"): ``T_a_b`` maps points in frame b into frame a
(``p_a = T_a_b @ p_b``); camera frames are OpenCV optical frames (x right, y down, z forward);
SI units in data; pixel centres at integer coordinates.
"""

__version__ = "0.1.0"

from robotrack_data.errors import RtdError

__all__ = ["RtdError", "__version__"]

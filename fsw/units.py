"""Units and constants, defined once (SI inside the project; these convert at its edges)."""
from __future__ import annotations

import math

RAD_S_PER_RPM = 2.0 * math.pi / 60.0        #: 1 rpm in rad/s
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)      #: 1 rad/s in rpm
ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0   #: 1 rad in arcsec
DEG_PER_RAD = 180.0 / math.pi               #: 1 rad in degrees

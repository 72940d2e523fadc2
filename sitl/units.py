"""Unit conversions the SITL's wire and loop use: integer clocks (s, ms, µs, ns) and lengths.

Owns: the factors only. Must not touch: frames (:mod:`companion.model.frames` owns those) or any
message layout.
"""

from __future__ import annotations

US_PER_S = 1_000_000
MS_PER_S = 1000.0
US_PER_MS = 1000
NS_PER_US = 1000
MM_PER_M = 1000.0
CM_PER_M = 100.0
CDEG_PER_DEG = 100.0
#: latitude and longitude as MAVLink integers are degrees × 1e7
DEGE7_PER_DEG = 1e7

__all__ = ["CDEG_PER_DEG", "CM_PER_M", "DEGE7_PER_DEG", "MM_PER_M", "MS_PER_S", "NS_PER_US", "US_PER_MS",
           "US_PER_S"]

"""mmsba: photogrammetric bundle adjustment toolkit for land mobile mapping systems.

Frames and units are fixed in docs/conventions.md; radians and SI units inside,
degrees only at I/O.
"""

__version__ = "0.1.0"

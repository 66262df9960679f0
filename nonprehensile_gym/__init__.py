"""nonprehensile-gym: a benchmark for non-prehensile 6D object pose alignment.

Subpackages:
    objects: the object library (procedural44, imported housekeep44, any set by path).
"""

__version__ = "0.1.0"

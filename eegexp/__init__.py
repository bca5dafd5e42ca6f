"""eegexp: deep-learning EEG electrode detection with automatically generated labels.

Reproduces Gessert et al., "Towards Deep Learning-Based EEG Electrode Detection Using
Automatically Generated Labels". Lengths are millimetres, transforms are 4x4 ``T_a_b``
(points in frame b to frame a) throughout; docs/artifacts.md has the conventions and every file.
"""

__version__ = "0.1.0"

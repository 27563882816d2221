"""The class labels of the method (docs/method.md §1), one definition shared by the scenes, the data
readers, training, metrics and the command line."""

from __future__ import annotations

BACKGROUND = 0
OUTER_EDGE = 1  # the collar's outer 1.5 cm band
INNER_EDGE = 2  # the rest of the collar
CLOTH = 3
# Label value that training and evaluation skip (pixels from outside the image after a
# geometric augmentation, NYUDv2's void class, unlabelled LabelMe regions if asked).
IGNORE_INDEX = 255

CLASS_NAMES = ("background", "outer_edge", "inner_edge", "cloth")
NUM_CLASSES = len(CLASS_NAMES)

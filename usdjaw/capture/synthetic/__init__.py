"""The synthetic subject: a kinematic TMJ model, its motion, meshes and files.

There is no public jaw capture data, so this is the project's ground truth:
the demo and the tests run on it, and the capture renderer films it. Besides
the presets, :mod:`.family` draws random subjects from documented ranges.
"""

from usdjaw.capture.synthetic.anatomy import DEFAULT_SUBJECT, PRESETS, RANDOM_SUBJECT, Anatomy, get_anatomy
from usdjaw.capture.synthetic.family import RANGES_CREATURE, RANGES_HUMAN, random_anatomy
from usdjaw.capture.synthetic.subject import SUBJECT_FILES, SyntheticSubject, make_subject, write_subject
from usdjaw.capture.synthetic.tmj import TMJModel

__all__ = [
    "DEFAULT_SUBJECT",
    "PRESETS",
    "RANDOM_SUBJECT",
    "RANGES_HUMAN",
    "RANGES_CREATURE",
    "random_anatomy",
    "Anatomy",
    "get_anatomy",
    "SUBJECT_FILES",
    "SyntheticSubject",
    "make_subject",
    "write_subject",
    "TMJModel",
]

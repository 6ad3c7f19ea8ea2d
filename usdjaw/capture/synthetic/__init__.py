"""The synthetic subject: a kinematic TMJ model, its motion, meshes and files.

There is no public jaw capture data, so this is the project's ground truth:
the demo and the tests run on it, and the capture renderer films it.
"""

from usdjaw.capture.synthetic.anatomy import DEFAULT_SUBJECT, PRESETS, Anatomy, get_anatomy
from usdjaw.capture.synthetic.subject import SUBJECT_FILES, SyntheticSubject, make_subject, write_subject
from usdjaw.capture.synthetic.tmj import TMJModel

__all__ = [
    "DEFAULT_SUBJECT",
    "PRESETS",
    "Anatomy",
    "get_anatomy",
    "SUBJECT_FILES",
    "SyntheticSubject",
    "make_subject",
    "write_subject",
    "TMJModel",
]

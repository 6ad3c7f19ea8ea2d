"""Everything that touches USD: the JawRig prim, the UsdSkel character, the bake, validation.

The modules, each with its own ``__all__``:

- :mod:`~usdjaw.author.stage`: layer metadata, atomic writes, opening inputs
- :mod:`~usdjaw.author.convert`: numpy <-> Gf / Vt (the one matrix transpose)
- :mod:`~usdjaw.author.rig_prim`: :class:`RigData` <-> JawRig prim
- :mod:`~usdjaw.author.controls`: slider / chin control curves on the rig
- :mod:`~usdjaw.author.character`: the character asset
- :mod:`~usdjaw.author.bake`: the SkelAnimation layer
- :mod:`~usdjaw.author.validate`: UsdValidation plus the JawRig rules

The names below are the ones a pipeline script needs.
"""

from usdjaw.author.bake import write_animation
from usdjaw.author.character import write_character
from usdjaw.author.controls import ControlCurves, read_control_curves
from usdjaw.author.rig_prim import RigData, define_jaw_rig, find_jaw_rigs, read_jaw_rig
from usdjaw.author.stage import open_stage
from usdjaw.author.validate import Issue, validate_file, validate_stage

__all__ = [
    "RigData",
    "define_jaw_rig",
    "read_jaw_rig",
    "find_jaw_rigs",
    "ControlCurves",
    "read_control_curves",
    "write_character",
    "write_animation",
    "open_stage",
    "Issue",
    "validate_file",
    "validate_stage",
]

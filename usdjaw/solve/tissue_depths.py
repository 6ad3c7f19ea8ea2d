"""Mean facial soft-tissue depths of adults at craniometric landmarks, mm: the one table the registration uses.

The face-scan registration (:mod:`usdjaw.solve.register_face`, paper §4.2)
places a generic skull and mandible under a scanned face by asking the skin
to lie these distances from the bone at these landmarks, along the bone's
outward normal.

Source
------
Pooled adult means of the kind tabulated in the forensic literature the
paper cites: De Greef S., Claes P., Vandermeulen D., Mollemans W., Suetens P.,
Willems G. (2006), "Large-scale in-vivo Caucasian facial soft tissue
thickness database for craniofacial reconstruction", Forensic Science
International 159S, S126-S146; and the pooled "T-Table" of Stephan C.N. and
Simpson E.K. (2008), "Facial soft tissue depths in craniofacial
identification (part I): an analytical review of the published adult data",
Journal of Forensic Sciences 53(6), 1257-1272. The figures below are those
means rounded to 0.5 mm (sexes and body builds pooled); the spread between
studies and between individuals is 1-3 mm at most landmarks (more over the
masseter and at gonion), far larger than the rounding. docs/design-notes.md
#face-scan-registration says how the registration uses them and what their
spread means for a real subject. Check the figures against the publications
before relying on them for a particular population.

Each entry: landmark name -> (bone, depth mm, bilateral). A bilateral
landmark stands for the left and the right one, with the same depth.
"""

from __future__ import annotations

__all__ = ["TISSUE_DEPTHS_MM", "TISSUE_DEPTH_SOURCE", "landmark_depths"]

#: The citation printed with registration results and in the docs.
TISSUE_DEPTH_SOURCE = (
    "De Greef et al. 2006, Forensic Sci. Int. 159S:S126-S146; Stephan & Simpson 2008, J. Forensic Sci. "
    "53(6):1257-1272 (pooled adult means, rounded to 0.5 mm)"
)

#: landmark -> (bone, mean depth mm, bilateral)
TISSUE_DEPTHS_MM: dict[str, tuple[str, float, bool]] = {
    "glabella": ("skull", 5.5, False),       # most forward point between the brow ridges
    "nasion": ("skull", 6.5, False),         # frontonasal suture, the deepest point of the nasal root
    "supraorbital": ("skull", 6.0, True),    # mid upper orbital rim
    "infraorbital": ("skull", 7.0, True),    # mid lower orbital rim
    "zygion": ("skull", 6.0, True),          # most lateral point of the zygomatic arch
    "mid_philtrum": ("skull", 11.5, False),  # maxilla in the mid-line, between nose and upper incisors
    "supramentale": ("jaw", 11.0, False),    # deepest point of the mandible's mid-line under the incisors
    "pogonion": ("jaw", 11.0, False),        # most forward point of the chin
    "menton": ("jaw", 7.0, False),           # lowest point of the chin
    "mid_mandible": ("jaw", 10.0, True),     # lower border of the body below the first molar
    "gonion": ("jaw", 13.0, True),           # angle of the mandible
    "mid_ramus": ("jaw", 17.5, True),        # over the masseter, middle of the ramus
}


def landmark_depths() -> dict[str, tuple[str, float]]:
    """The table with bilateral landmarks split into ``NAME_left`` and ``NAME_right``.

    Returns
    -------
    depths : dict of str -> (bone, depth mm)
    """
    out = {}
    for name, (bone, depth, bilateral) in TISSUE_DEPTHS_MM.items():
        for side in ("_left", "_right") if bilateral else ("",):
            out[name + side] = (bone, depth)
    return out

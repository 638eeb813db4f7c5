"""Which of the core's optional C kernels are built (setup.py compiles them with the package; each has a numpy
twin that runs when its kernel is not there, with the same answers). The node warns and `bench` records from
this one list."""
from __future__ import annotations

from . import lanes, predicted_paths, resample
from .estimation import noise
from .models import scorer


def built() -> dict[str, bool]:
    """Each kernel's source file -> whether its extension imported."""
    return {"models/_hmm.c": scorer._hmm is not None, "_resample.c": resample._resample is not None,
            "_lanes.c": lanes._lanes is not None, "_paths.c": predicted_paths._paths is not None,
            "estimation/_noise.c": noise._noise is not None}

"""The two namespaces the laws are written against: numpy arrays and Python floats.

A law's formula is written once, as a function of a namespace ``xp`` (the
array-API convention): with :data:`VECTOR` it runs on numpy arrays for a fleet,
with :data:`SCALAR` on Python floats for the one robot of a robot process, where
numpy's per-call cost (about a microsecond) is ten to a hundred times the maths
(a follower's law and tracker: about 60 numpy calls). Both give the same numbers
to rounding (libm and numpy may differ in the last bit of a sine); the tests
compare them over random configurations.

Only what the formulas use is here: elementary functions, element-wise
``minimum``/``maximum``/``where``, ``isfinite`` and :func:`~formation_lib.angles.wrap`.
Booleans combine with ``&`` and ``|`` in both.

Examples
--------
>>> import numpy as np
>>> def hyp(xp, x, y):
...     return xp.sqrt(x * x + y * y)
>>> hyp(SCALAR, 3.0, 4.0), hyp(VECTOR, np.array([3.0]), np.array([4.0])).tolist()
(5.0, [5.0])
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np

from .angles import wrap, wrap1

__all__ = ["SCALAR", "VECTOR"]


def _where(cond: bool, a: Any, b: Any) -> Any:
    return a if cond else b


#: numpy: every argument may be an array (broadcast as numpy does).
VECTOR = SimpleNamespace(sqrt=np.sqrt, arctan2=np.arctan2, sin=np.sin, cos=np.cos,
                         abs=np.abs, minimum=np.minimum, maximum=np.maximum, where=np.where,
                         isfinite=np.isfinite, wrap=wrap)

#: Python floats: every argument is a float (or a bool for ``where``'s condition).
#: ``min``/``max`` agree with ``np.minimum``/``np.maximum`` on finite values, the
#: only ones the laws pass them.
SCALAR = SimpleNamespace(sqrt=math.sqrt, arctan2=math.atan2, sin=math.sin, cos=math.cos,
                         abs=abs, minimum=min, maximum=max, where=_where,
                         isfinite=math.isfinite, wrap=wrap1)

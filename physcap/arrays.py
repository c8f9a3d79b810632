"""The array types of every module's signatures (one definition, imported everywhere)."""

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

"""The compile options of the shared functions."""

from functools import partial

from numba import njit

# cached, numpy's error model (a division by zero gives inf/nan as in numpy, no exception path), and
# no reference counting (`_nrt=False`): the functions take and return scalars only, so the sim's
# kernel, compiled with the same flags, calls them without any reference-count traffic.
jit = partial(njit, cache=True, error_model="numpy", _nrt=False)

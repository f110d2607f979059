"""OMPL state spaces whose C++ object has no Python half, so AIT*'s hot virtual calls stay in C++.

A state space constructed from Python (``ob.RealVectorStateSpace(7)``) is a boost.python *wrapper*
object. Each of its virtual methods (``distance``, ``interpolate``, ``copyState``, ...) first asks
the Python object whether a Python subclass overrides it (``wrapper_base::get_override``: an
attribute lookup by name, a bound-method allocation, a dict lookup, all under the GIL) before it
runs the C++ method. AIT* calls ``distance`` millions of times in its nearest-neighbour queries and
its heuristics; measured with ``perf`` on a Global plan that found nothing in 6,000 termination
checks, 62 % of the process's time was in libpython, most of it that lookup, and only ~20 % in
OMPL's own code (docs/benchmarks.md, "Round 10").

A space made by OMPL's own C++ code has no Python half, so its virtual calls never leave C++.
OMPL's Python bindings have no factory for a bare ``RealVectorStateSpace``, but ``SE3StateSpace``'s
C++ constructor makes one (its translation component, 3-D): :func:`real_vector_space` takes that
component and grows it with ``addDimension``. It is the same C++ class with the same methods, so
a plan in it is the plan in a Python-made space, bit for bit (tests/experts/test_ompl_spaces.py);
only the per-call lookup is gone.
"""

from __future__ import annotations


def _ob():
    from ompl import base as ob

    return ob


def _bounded(space, dim: int, low, high):
    """`space` with bounds `low`/`high` ((dim,) sequences) set, when given."""
    if (low is None) != (high is None):
        raise ValueError("real_vector_space: give both low and high, or neither")
    if low is not None:
        if len(low) != dim or len(high) != dim:
            raise ValueError(f"real_vector_space: low and high need {dim} values, got {len(low)} and {len(high)}")
        bounds = _ob().RealVectorBounds(dim)
        for i in range(dim):
            bounds.setLow(i, float(low[i]))
            bounds.setHigh(i, float(high[i]))
        space.setBounds(bounds)
    return space


def real_vector_space(dim: int, low=None, high=None):
    """A C++-made ``ompl.base.RealVectorStateSpace`` of `dim` (≥ 3) dimensions, with bounds
    `low`/`high` ((dim,) sequences) when given; see the module docstring for why not
    ``ob.RealVectorStateSpace(dim)``."""
    dim = int(dim)
    if dim < 3:
        raise ValueError(f"real_vector_space needs dim >= 3 (it grows SE(3)'s 3-D translation space), got {dim}")
    # SE3StateSpace's C++ constructor adds a RealVectorStateSpace(3) made in C++; the shared pointer
    # keeps it alive after the SE(3) space is dropped. Growing it leaves the SE(3) space unusable,
    # and it is never used.
    space = _ob().SE3StateSpace().getSubspace(0)
    for _ in range(dim - 3):
        space.addDimension(0.0, 1.0)
    return _bounded(space, dim, low, high)


def python_made_real_vector_space(dim: int, low=None, high=None):
    """The same space constructed from Python, ``ob.RealVectorStateSpace(dim)``: a boost.python
    wrapper (every virtual call looks for a Python override). The reference that
    tests/experts/test_ompl_spaces.py and bench/ompl_spaces.py hold :func:`real_vector_space` to."""
    return _bounded(_ob().RealVectorStateSpace(int(dim)), int(dim), low, high)


__all__ = ["python_made_real_vector_space", "real_vector_space"]

# Static types for twiplab/integrate.py, read by Cython only (an augmenting .pxd, as twiplab/estimation.pxd:
# setup.py compiles integrate.py with these declarations; Python never reads this file). rk4_held_step, the
# board's and the simulator's undisturbed step on floats, takes C doubles where the source has floats: the
# same IEEE binary64 operations in the same order (setup.py: -ffp-contract=off; division still checked).
# What stays a Python object keeps Python semantics: eq. (4)'s terms (a Python closure, twiplab.model,
# called with Python floats), damping (its identity with ZERO, a held torque, is what skips it: exact, even
# for -0.0, inf or NaN), at_x (None or the terms' tuple). rk4_step and plant_derivative stay untyped: they
# take numpy arrays of many runs. tests/test_compiled_numeric.py compares this build with the source bit
# for bit.

import cython


@cython.locals(
    held=bint, h2=cython.double, v=cython.double,
    F_psi=cython.double, F_theta=cython.double, G_psi=cython.double, G_theta=cython.double,
    a2=cython.double, a4=cython.double,
    b1=cython.double, b2=cython.double, b3=cython.double, b4=cython.double,
    c1=cython.double, c2=cython.double, c3=cython.double, c4=cython.double,
    d1=cython.double, d2=cython.double, d3=cython.double, d4=cython.double,
    h6=cython.double,
)
cpdef tuple rk4_held_step(
    terms, double h, double x1, double x2, double x3, double x4, double drive, damping=*, at_x=*,
)

# Static types for twiplab/sensors.py, read by Cython only (an augmenting .pxd, as twiplab/estimation.pxd:
# setup.py compiles sensors.py with these declarations; Python never reads this file). What the simulated
# board calls every period (SensorModel.sample, _accel_mag, encoder_counts_of) takes C doubles where the
# source has floats: the same IEEE binary64 operations in the same order (setup.py: -ffp-contract=off),
# division by zero still raises (cdivision off), and math.sin, math.cos and math.floor are still the math
# module's (floor returns a Python int, of any size). What stays a Python object keeps Python semantics:
# the counts (Python ints: the encoders' wrap to int32 is Python int arithmetic), the encoder signs and
# offsets, the noise block, the parameters, the mounting. _i16 and the array views (imu_counts, imu_true,
# encoder_counts, SensorScales) stay untyped: they take sequences, numpy arrays and ints. The biases and
# LSBs are C ctuples of doubles (floats in the source: SensorParams makes them so); _body stays a Python
# tuple (Cython 3.2 cannot unpack a nested ctuple), as does _accel_mag's result.
# tests/test_compiled_numeric.py compares this build with the source bit for bit.

import cython


cdef class SensorModel:
    cdef public object params, scales, _rng, mounting
    cdef public list _block
    cdef public Py_ssize_t _noise_index
    cdef public bint _remount
    cdef public (double, double, double) _gyro_bias, _accel_bias, _mag_bias, _lsb
    cdef public tuple _body, _noise_std, _encoder
    cdef public double _accel_y, _mag_y, _rad_per_count

    @cython.locals(nominal=object)
    cpdef tuple encoder_counts_of(self, double wheel_rad, double pitch_rad)

    @cython.locals(
        h=cython.double, g=cython.double, radius=cython.double, bx=cython.double, bz=cython.double,
        s=cython.double, c=cython.double, linear=cython.double,
        accel=tuple,
    )
    cpdef tuple _accel_mag(self, double theta, double pitch_rate, double wheel_accel, double pitch_accel)

    @cython.locals(
        ax=cython.double, az=cython.double, mx=cython.double, mz=cython.double,
        i=Py_ssize_t, block=list,
        noise_gy=cython.double, noise_ax=cython.double, noise_az=cython.double,
        noise_mx=cython.double, noise_mz=cython.double,
        _=cython.double,
        gb=(cython.double, cython.double, cython.double),
        ab=(cython.double, cython.double, cython.double),
        mb=(cython.double, cython.double, cython.double),
        gl=cython.double, al=cython.double, ml=cython.double,
        v1=cython.double, v3=cython.double, v5=cython.double, v6=cython.double, v8=cython.double,
        counts=tuple,
    )
    cpdef tuple sample(self, double theta, double pitch_rate, double wheel_accel, double pitch_accel)

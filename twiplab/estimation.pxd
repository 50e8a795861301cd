# Static types for twiplab/estimation.py, read by Cython only (an "augmenting .pxd": setup.py compiles
# estimation.py with these declarations; Python never reads this file, and the installed package runs the .py
# as it is where nothing was compiled). The arithmetic stays the source's, operation for operation: a
# `double` is an IEEE binary64 like a Python float, + - * / are the same correctly rounded operations
# (setup.py: -ffp-contract=off, no fused multiply-add), division by zero still raises ZeroDivisionError
# (cdivision off), and every math.* call is still the math module's function (its ValueError on a domain
# error included). What stays a Python object keeps Python semantics: None-able values (_t_prev), the
# sample counters, the encoder counts and their unwrapping (Python ints: any size, no overflow), the
# encoder offsets, the magnetometer flag, the magnetometer's counts (converted only where the source
# multiplies them: unused, they may be anything). The gyro's and accelerometer's counts become doubles
# where the source converts them (int * float: the same correctly rounded conversion, OverflowError alike).
# Called directly with Python ints, MahonyFilter.update_components and AngleTrackingObserver.update take
# them as doubles (the source would multiply ints exactly: the same unless a product exceeds 2^53).
# tests/test_compiled.py compares this build with the source bit for bit.

import cython

cdef double _SMALL_ANGLE


cdef class MahonyFilter:
    cdef public double kp, ki, _bias_limit, _bx, _by, _bz
    cdef public object use_magnetometer
    cdef public tuple _q
    cdef public bint _initialised

    @cython.locals(
        q0=cython.double, q1=cython.double, q2=cython.double, q3=cython.double,
        vx=cython.double, vy=cython.double, vz=cython.double,
        norm2=cython.double, inv=cython.double, ex=cython.double, ey=cython.double, ez=cython.double,
        r00=cython.double, r01=cython.double, r02=cython.double,
        r10=cython.double, r11=cython.double, r12=cython.double,
        hx=cython.double, hy=cython.double, hz=cython.double, bh=cython.double,
        wx=cython.double, wy=cython.double, wz=cython.double,
        cx=cython.double, cy=cython.double, cz=cython.double, along_up=cython.double,
        ki=cython.double, limit=cython.double, k=cython.double,
        bx=cython.double, by=cython.double, bz=cython.double,
        kp=cython.double, half_dt=cython.double, angle2=cython.double, angle=cython.double,
        c=cython.double, s=cython.double,
        n0=cython.double, n1=cython.double, n2=cython.double, n3=cython.double, q=tuple,
    )
    cpdef tuple update_components(
        self, double gx, double gy, double gz, double ax, double ay, double az,
        double mx, double my, double mz, double dt,
    )


cdef class AngleTrackingObserver:
    cdef public double bandwidth_hz, damping, _angle, _rate, _dt, _alpha, _beta_over_dt
    cdef public bint _initialised
    cdef public dict _gains_by_dt

    @cython.locals(
        alpha=cython.double, beta=cython.double,
        predicted=cython.double, residual=cython.double, angle=cython.double, rate=cython.double,
    )
    cpdef tuple update(self, double measured_angle_rad, double dt_s)


cdef class StateEstimator:
    cdef public double _accel_filter_s, _accel_scale, _gyro_scale, _mag_scale, _rad_per_half_count
    cdef public double _imu_height, _wheel_radius, _pitch_rate_lp, _wheel_rate_lp
    cdef public double _gyro_prev_x, _gyro_prev_y, _gyro_prev_z
    cdef public double last_dt_s, reset_after_gap_s
    cdef public object _enc_left, _enc_left_raw, _enc_right, _enc_right_raw
    cdef public object _t_prev, _use_mag, scales
    cdef public object encoder_offset_left_counts, encoder_offset_right_counts
    cdef public object samples, rejected_samples, gap_resets
    cdef public tuple _state
    cdef public MahonyFilter attitude
    cdef public AngleTrackingObserver wheel

    @cython.locals(attitude=MahonyFilter, wheel=AngleTrackingObserver)
    cpdef tuple internals(self)

    @cython.locals(
        gyro_x=cython.double, gyro_y=cython.double, gyro_z=cython.double,
        accel_x=cython.double, accel_y=cython.double, accel_z=cython.double,
        gs=cython.double, a_s=cython.double, ms=cython.double,
        gx=cython.double, gy=cython.double, gz=cython.double,
        ax=cython.double, ay=cython.double, az=cython.double,
        mx=cython.double, my=cython.double, mz=cython.double,
        attitude=MahonyFilter, wheel=AngleTrackingObserver,
        dt=cython.double,
        encoder_angle=cython.double, encoder_rate=cython.double,
        pitch_rate_now=cython.double, k=cython.double, d_wheel=cython.double, d_pitch=cython.double,
        linear=cython.double, pitch_prev=cython.double, h=cython.double,
        q0=cython.double, q1=cython.double, q2=cython.double, q3=cython.double,
        r21=cython.double, r22=cython.double, pitch=cython.double, pitch_rate=cython.double, state=tuple,
    )
    cpdef tuple update_counts(self, double t_s, enc_left, enc_right, imu_counts)

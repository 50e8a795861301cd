"""Build the controller an experiment asks for."""

from __future__ import annotations

import numpy as np

from twiplab.config import Experiment
from twiplab.control.base import Controller, NoController
from twiplab.control.lqr import LqrController, lqr_gain
from twiplab.control.pid import PidController
from twiplab.control.smc import SlidingModeController
from twiplab.design import SmcDesign, design_smc
from twiplab.errors import ConfigError, DesignError
from twiplab.model import Coefficients, linearise


def smc_design_for(exp: Experiment) -> SmcDesign:
    c = Coefficients.from_parameters(exp.plant.params)
    lin = linearise(c)
    Q = None if exp.controller.Q is None else np.array(exp.controller.Q, dtype=float)
    try:
        return design_smc(c, lin, exp.controller.delta, Q)
    except DesignError as exc:
        raise ConfigError(exp.source, exc.key, exc.problem) from None


def lqr_gain_for(exp: Experiment) -> np.ndarray:
    lin = linearise(Coefficients.from_parameters(exp.plant.params))
    q = exp.controller.lqr.Q
    Q = np.array(q, dtype=float)
    if Q.ndim == 1:
        Q = np.diag(Q)
    try:
        return lqr_gain(lin.A, lin.B, np.asarray(Q, dtype=float), exp.controller.lqr.R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(exp.source, "controller.lqr", f"Riccati equation has no solution: {exc}") from None


def make_controller(exp: Experiment) -> Controller:
    cfg = exp.controller
    x_d = exp.reference.x_d
    if cfg.type == "smc":
        return SlidingModeController(
            smc_design_for(exp),
            cfg.rho,
            cfg.beta_expr,
            cfg.gamma_expr,
            cfg.switching,
            cfg.boundary_layer,
            x_d,
        )
    if cfg.type == "lqr":
        return LqrController([float(k) for k in lqr_gain_for(exp).ravel()], x_d)
    if cfg.type == "pid":
        p = cfg.pid
        return PidController(
            p.pitch_kp,
            p.pitch_ki,
            p.pitch_kd,
            p.wheel_kp,
            p.wheel_kd,
            p.max_pitch_ref_rad,
            p.integral_limit,
            1.0 / cfg.rate_hz,
            x_d,
        )
    return NoController()

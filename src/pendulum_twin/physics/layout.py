"""The packed vectors the compiled code reads, each defined once by its list of names.

Compiled code cannot take a :class:`~pendulum_twin.physics.params.Params` object, so the
state, the parameters, the derived constants and the sensor constants travel as flat
float64 vectors.  Each layout below is a tuple of names; every index constant is looked
up by name in that tuple (``P_M = PARAM_NAMES.index("cart.mass")``), so no two lists can
drift apart and reordering a tuple moves every index with it.  numba reads module-level
integers as compile-time constants, so ``p[P_M]`` costs the same as ``p[0]``.
"""

from __future__ import annotations

import numpy as np

#: The state vector (last axis of every state array), SI units; MODEL.md section 1.
#: With ``motor.inductance == 0`` the current is algebraic: the slot holds the current
#: at that state under the command of the step that led to it.
STATE_NAMES: tuple[str, ...] = ("x", "x_dot", "theta", "theta_dot", "current")
N_STATE = len(STATE_NAMES)
S_X = STATE_NAMES.index("x")
S_XD = STATE_NAMES.index("x_dot")
S_TH = STATE_NAMES.index("theta")
S_THD = STATE_NAMES.index("theta_dot")
S_I = STATE_NAMES.index("current")

#: The dry-friction sign of a body at rest (the sx, sth of rhs_c: its dry term left out),
#: as a numpy int64: a Python ``0`` passed by compiled code is typed ``Literal[int](0)``
#: and makes numba compile the callee (and all it calls) once more, only for it.
AT_REST = np.int64(0)

#: The packed parameter vector (``Params.to_array()``; the [sensors] section excluded).
PARAM_NAMES: tuple[str, ...] = (
    "cart.mass", "cart.viscous", "cart.dry",
    "pendulum.mass", "pendulum.length", "pendulum.inertia", "pendulum.viscous", "pendulum.dry", "pendulum.drag",
    "motor.k", "motor.resistance", "motor.inductance", "motor.inertia", "motor.viscous",
    "drive.supply_voltage", "drive.bridge_drop", "drive.pulley_radius",
    "track.half_length", "track.restitution", "world.g",
    "cart.static_ratio", "pendulum.static_ratio", "drive.bridge_resistance",
)
N_PARAMS = len(PARAM_NAMES)
P_M = PARAM_NAMES.index("cart.mass")
P_CX = PARAM_NAMES.index("cart.viscous")
P_FC = PARAM_NAMES.index("cart.dry")
P_MP = PARAM_NAMES.index("pendulum.mass")
P_L = PARAM_NAMES.index("pendulum.length")
P_I = PARAM_NAMES.index("pendulum.inertia")
P_CTH = PARAM_NAMES.index("pendulum.viscous")
P_TAUC = PARAM_NAMES.index("pendulum.dry")
P_CD = PARAM_NAMES.index("pendulum.drag")
P_K = PARAM_NAMES.index("motor.k")
P_R = PARAM_NAMES.index("motor.resistance")
P_IND = PARAM_NAMES.index("motor.inductance")
P_J = PARAM_NAMES.index("motor.inertia")
P_B = PARAM_NAMES.index("motor.viscous")
P_VS = PARAM_NAMES.index("drive.supply_voltage")
P_VD = PARAM_NAMES.index("drive.bridge_drop")
P_RP = PARAM_NAMES.index("drive.pulley_radius")
P_XMAX = PARAM_NAMES.index("track.half_length")
P_REST = PARAM_NAMES.index("track.restitution")
P_G = PARAM_NAMES.index("world.g")
P_SX = PARAM_NAMES.index("cart.static_ratio")
P_STH = PARAM_NAMES.index("pendulum.static_ratio")
P_RD = PARAM_NAMES.index("drive.bridge_resistance")

#: The derived constants of one rig (:func:`pendulum_twin.physics.dynamics.constants`),
#: computed once per step or once per rig in the batch kernels, so the hot path
#: multiplies instead of dividing.  A plain tuple in compiled code.
CONST_NAMES: tuple[str, ...] = (
    "m_eq",           # M + m + J / r^2: cart, rod and the motor rotor reflected [kg]
    "m_l",            # m l [kg m]
    "j_p",            # I + m l^2, the rod about the pivot [kg m^2]
    "m_g_l",          # m g l [N m]
    "c_lin",          # cart viscous + reflected motor viscous B / r^2 [N s/m]
    "f_c",            # cart's kinetic dry friction [N]
    "c_th",           # pivot viscous [N m s]
    "tau_c",          # pivot's kinetic dry friction [N m]
    "c_d",            # air drag on the rod [N m s^2]
    "k_r",            # k / r: force per amp = back-EMF per m/s [N/A]
    "inv_r",          # 1 / R [1/Ohm]
    "inv_vs",         # 1 / V_s [1/V]
    "v_full",         # V_s - V_d, the full drive voltage [V]
    "ind",            # L [H]
    "inv_ind",        # 1 / L, 0 when L = 0 [1/H]
    "r",              # R [Ohm]
    "x_max",          # track half length [m]
    "restitution",    # e of the end stops
    "f_s",            # cart's static dry friction (break-away limit) [N]
    "tau_s",          # pivot's static dry friction (break-away limit) [N m]
    "r_drive",        # R + R_d, the motor circuit's resistance while the bridge drives [Ohm]
    "inv_r_drive",    # 1 / (R + R_d) [1/Ohm]
)
C_MEQ = CONST_NAMES.index("m_eq")
C_ML = CONST_NAMES.index("m_l")
C_JP = CONST_NAMES.index("j_p")
C_MGL = CONST_NAMES.index("m_g_l")
C_LIN = CONST_NAMES.index("c_lin")
C_FC = CONST_NAMES.index("f_c")
C_CTH = CONST_NAMES.index("c_th")
C_TAUC = CONST_NAMES.index("tau_c")
C_CD = CONST_NAMES.index("c_d")
C_KR = CONST_NAMES.index("k_r")
C_INVR = CONST_NAMES.index("inv_r")
C_INVVS = CONST_NAMES.index("inv_vs")
C_VFULL = CONST_NAMES.index("v_full")
C_IND = CONST_NAMES.index("ind")
C_INVIND = CONST_NAMES.index("inv_ind")
C_R = CONST_NAMES.index("r")
C_XMAX = CONST_NAMES.index("x_max")
C_REST = CONST_NAMES.index("restitution")
C_FS = CONST_NAMES.index("f_s")
C_TAUS = CONST_NAMES.index("tau_s")
C_RD = CONST_NAMES.index("r_drive")
C_INVRD = CONST_NAMES.index("inv_r_drive")

#: The [sensors] fields a compiled reading needs (:func:`pendulum_twin.physics.sensors.sensor_array`).
SENSOR_NAMES: tuple[str, ...] = ("accel_radius", "accel_counts_per_g", "accel_x_offset",
                                 "accel_z_offset", "accel_x_sign", "accel_noise",
                                 "encoder_metres_per_count", "accel_x_gain_ratio")
SA_RADIUS = SENSOR_NAMES.index("accel_radius")
SA_COUNTS_PER_G = SENSOR_NAMES.index("accel_counts_per_g")
SA_X_OFFSET = SENSOR_NAMES.index("accel_x_offset")
SA_Z_OFFSET = SENSOR_NAMES.index("accel_z_offset")
SA_X_SIGN = SENSOR_NAMES.index("accel_x_sign")
SA_NOISE = SENSOR_NAMES.index("accel_noise")
SA_METRES_PER_COUNT = SENSOR_NAMES.index("encoder_metres_per_count")
SA_X_GAIN_RATIO = SENSOR_NAMES.index("accel_x_gain_ratio")

"""The motion of the accelerometer's mount frame F along a log, from the nominal rigid model.

The accelerometer model of Chen & Tomizuka (2014) eq. (16) (and of Wang et al. eq. 10) is the
specific force at the sensor point S, written here in the mount frame F (the body or frame
that ``meta["accel_mount"]`` names) for a lever arm p_FS (in F):

    f_F(p_FS) = a_WFo_F + α_WF_F × p_FS + ω_WF_F × (ω_WF_F × p_FS) − g_F,           # eq. (16)

the reading then f_S = diag(s) R_SF f_F + b (scale s, bias b, :mod:`.batch`). Every term but
p_FS is a per-sample quantity of the joint trajectory, computed once from Drake's
MultibodyPlant of the nominal model (:func:`mount_frame_motion`); a calibration then costs
vector operations only.

The joint stiffness enters through the load-side trajectory q_l = N⁻¹q_m − δ (eq. 3): a change
Δq of the trajectory changes the terms to first order through the frame's Jacobians (kept per
sample): Δω = J_ω Δq̇, Δα = J_ω Δq̈, Δa = J_v Δq̈ (the J̇ terms, products of two small
quantities, are dropped), and the gravity direction turns with the link,
g_F(q + Δq) = g_F − (J_ω Δq) × g_F (:meth:`MountFrameMotion.perturbed`).
"""

import dataclasses as dc

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from drake_jointest.plant.rigid import RigidRobot
from drake_jointest.validation import ConfigError


def _skew(w: np.ndarray) -> np.ndarray:
    """[w×] for each row of w (T, 3): (T, 3, 3)."""
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return S


@dc.dataclass
class MountFrameMotion:
    """Per-sample motion of F in W, every vector expressed in F (T samples, n joints).

    ``W2_F`` = [ω×][ω×] is kept as its own term: a low-pass of the specific force is then
    the same low-pass of each term (eq. 16 is linear in a, α, W2 and g for a given p_FS),
    which the product of low-passed angular velocities would not be (:meth:`filtered`)."""

    w_F: np.ndarray        # (T, 3) ω_WF_F
    alpha_F: np.ndarray    # (T, 3) α_WF_F
    a_Fo_F: np.ndarray     # (T, 3) a_WFo_F
    g_F: np.ndarray        # (T, 3) gravity in F
    Jw_F: np.ndarray       # (T, 3, n) angular velocity Jacobian of F w.r.t. v, in F
    Jv_F: np.ndarray       # (T, 3, n) translational velocity Jacobian of Fo w.r.t. v, in F
    W2_F: np.ndarray = None  # (T, 3, 3) [ω×]²; None: from w_F

    def __post_init__(self):
        if self.W2_F is None:
            S = _skew(self.w_F)
            self.W2_F = S @ S

    @property
    def num_samples(self) -> int:
        return self.w_F.shape[0]

    def specific_force(self, p_FS: np.ndarray) -> np.ndarray:
        """f_F at the point p_FS (3,) of F, (T, 3): eq. (16) in F."""
        p = np.asarray(p_FS, float).reshape(3)
        return (self.a_Fo_F + np.cross(self.alpha_F, p[None, :]) + self.W2_F @ p - self.g_F)

    def filtered(self, lowpass) -> "MountFrameMotion":
        """Every term passed through ``lowpass`` (a linear filter along axis 0, e.g. a
        zero-phase Butterworth): the specific force of the result is the low-passed specific
        force, for every p_FS."""
        T = self.num_samples
        return MountFrameMotion(
            w_F=lowpass(self.w_F), alpha_F=lowpass(self.alpha_F), a_Fo_F=lowpass(self.a_Fo_F),
            g_F=lowpass(self.g_F), Jw_F=self.Jw_F, Jv_F=self.Jv_F,
            W2_F=lowpass(self.W2_F.reshape(T, 9)).reshape(T, 3, 3))

    def perturbed(self, *, dq: np.ndarray, dv: np.ndarray, da: np.ndarray
                  ) -> "MountFrameMotion":
        """The motion of the trajectory q + dq (with dv, da its rates), to first order (module
        doc). dq, dv, da: (T, n)."""
        dw = np.einsum("tij,tj->ti", self.Jw_F, dv)
        dalpha = np.einsum("tij,tj->ti", self.Jw_F, da)
        da_o = np.einsum("tij,tj->ti", self.Jv_F, da)
        dphi = np.einsum("tij,tj->ti", self.Jw_F, dq)
        S, dS = _skew(self.w_F), _skew(dw)
        return dc.replace(self, w_F=self.w_F + dw, alpha_F=self.alpha_F + dalpha,
                          a_Fo_F=self.a_Fo_F + da_o,
                          g_F=self.g_F - np.cross(dphi, self.g_F),
                          W2_F=self.W2_F + dS @ S + S @ dS)

    def select(self, rows: np.ndarray) -> "MountFrameMotion":
        """The samples ``rows`` only."""
        return MountFrameMotion(**{f.name: getattr(self, f.name)[rows] for f in dc.fields(self)})


def mount_frame(robot: RigidRobot, name: str):
    """The plant frame called ``name`` (a body's frame or a named frame); ConfigError listing
    the choices otherwise."""
    plant = robot.plant
    if plant.HasBodyNamed(name):
        return plant.GetBodyByName(name).body_frame()
    if plant.HasFrameNamed(name):
        return plant.GetFrameByName(name)
    raise ConfigError(f"accel_mount.body = {name!r} is neither a body nor a frame of the model")


def mount_frame_motion(*, robot: RigidRobot, frame: str, q: np.ndarray, v: np.ndarray,
                       vdot: np.ndarray) -> MountFrameMotion:
    """:class:`MountFrameMotion` of the frame named ``frame`` along (T, n) arrays q, v, v̇ of
    the rigid model (one Drake kinematics query per sample)."""
    plant = robot.plant
    frame_F = mount_frame(robot, frame)
    frame_W = plant.world_frame()
    context = plant.CreateDefaultContext()
    q, v, vdot = (np.asarray(x, float) for x in (q, v, vdot))
    T, n = q.shape
    if n != robot.num_joints or v.shape != q.shape or vdot.shape != q.shape:
        raise ConfigError(f"q, v, vdot must be (T, {robot.num_joints}) arrays, got "
                          f"{q.shape}, {v.shape}, {vdot.shape}")
    g_W = plant.gravity_field().gravity_vector()
    kV = JacobianWrtVariable.kV
    origin = np.zeros((3, 1))
    out = {k: np.empty((T, 3)) for k in ("w_F", "alpha_F", "a_Fo_F", "g_F")}
    Jw_F, Jv_F = np.empty((T, 3, n)), np.empty((T, 3, n))
    for k in range(T):
        plant.SetPositionsAndVelocities(context, np.concatenate((q[k], v[k])))
        R_FW = frame_F.CalcRotationMatrixInWorld(context).matrix().T
        J = plant.CalcJacobianSpatialVelocity(context, kV, frame_F, origin, frame_W, frame_W)
        Ab = plant.CalcBiasSpatialAcceleration(context, kV, frame_F, origin, frame_W, frame_W)
        Jw, Jv = R_FW @ J[:3], R_FW @ J[3:]
        Jw_F[k], Jv_F[k] = Jw, Jv
        out["w_F"][k] = Jw @ v[k]
        out["alpha_F"][k] = Jw @ vdot[k] + R_FW @ Ab.rotational()
        out["a_Fo_F"][k] = Jv @ vdot[k] + R_FW @ Ab.translational()
        out["g_F"][k] = R_FW @ g_W
    return MountFrameMotion(Jw_F=Jw_F, Jv_F=Jv_F, **out)

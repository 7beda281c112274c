"""A joint PD with gravity compensation: τ = K (q_d − q) + D (q̇_d − q̇) + g(q).

A panda bench controller is a core class like this one: declared parameters
(default, description, range), ``MODEL_METHODS`` if it needs the nominal model
(the node and the engine pass it in), and four hooks. No ROS import: the
controller node and the in-process engine drive the same object.
"""
import numpy as np

from panda_bench_controllers.base import NONNEG, Controller, ParamSpec, joint_vector, per_joint


class GravityCompensatedPd(Controller):
    name = "example_pd"                  # ROS name: <name>/state, <name>/commands
    COMMAND_INTERFACE = "position"       # <name>/commands values are joint positions
    MODEL_METHODS = ("gravity",)         # g(q) of the plant preset's nominal model
    GAINS_FILE = "example_pd.yaml"       # default gains, next to this module
    PARAMETERS = {
        "kp": ParamSpec(joint_vector(400, 400, 400, 400, 150, 100, 30), "stiffness per joint, N·m/rad", NONNEG),
        "kd": ParamSpec(joint_vector(25, 25, 25, 25, 8, 8, 4), "damping per joint, N·m·s/rad", NONNEG),
    }

    def _on_configure(self, params: dict) -> None:
        self.kp, self.kd = params["kp"], params["kd"]
        self.error = np.zeros(7)

    def _on_activate(self, t, q, qd) -> None:
        self.error = np.zeros(7)         # state is reset from the first measurement

    def _compute(self, t, q, qd) -> np.ndarray:
        q_d, qd_d, _ = self._goal(t)     # shared JTC sampler; a step schedule is a setpoint
        self.error = q_d - q
        return self.kp * self.error + self.kd * (qd_d - qd) + self.model.gravity(q)

    def _labels(self) -> list[str]:
        return per_joint("error")        # <name>/state layout

    def state_values(self) -> np.ndarray:
        return self.error.copy()

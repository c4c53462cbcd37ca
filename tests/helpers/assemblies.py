"""Assemblies of named parts simulated without phctl: a DC motor driving a pendulum through a
torsion shaft, and a chain of masses joined by springs, written out from their physics and
integrated by scipy's DOP853 (``reference_systems.simulate``), then written by the
interchange contract alone (``reference_systems.write_h5``)."""

from __future__ import annotations

import dataclasses

import numpy as np

from .reference_systems import simulate, sine_forces


@dataclasses.dataclass(frozen=True)
class MotorShaftArm:
    """dc-motor (phi, p) -- spring (dq) -- pendulum (theta, p): the shaft twists at the motor's
    speed minus the arm's, and its torque k dq brakes the motor and drives the arm.
    Inputs: the motor's voltage, the arm's torque."""

    L: float = 0.5
    R: float = 1.0
    K: float = 0.8
    J: float = 0.1
    b: float = 0.05
    k: float = 2.0
    m: float = 0.3
    l: float = 0.5  # noqa: E741 - the rod length, as the pendulum's spec names it
    g: float = 9.81
    c: float = 0.02  # the arm's damping (the pendulum's b)

    def file(self, arm: str) -> str:
        """The system file: motor and shaft known, the arm as ``arm`` says (a TOML line)."""
        return (
            f'[[part]]\nname = "motor"\nspec = "dc-motor:L={self.L},R={self.R},K={self.K},J={self.J},b={self.b}"\n'
            f"known = true\n"
            f'[[part]]\nname = "shaft"\nspec = "spring:k={self.k}"\nknown = true\n'
            f'[[part]]\nname = "arm"\nspec = "pendulum:m={self.m},l={self.l},b={self.c}"\n{arm}\n'
            '[[connect]]\na = "shaft.dq"\nb = "motor.p"\ngain = 1.0\n'
            '[[connect]]\na = "shaft.dq"\nb = "arm.p"\ngain = -1.0\n'
        )

    def field(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        phi, pm, dq, theta, pa = (x[..., i] for i in range(5))
        current, speed, torque = phi / self.L, pm / self.J, self.k * dq
        omega = pa / (self.m * self.l**2)
        return np.stack(
            [
                -self.R * current - self.K * speed + u[..., 0],
                self.K * current - self.b * speed - torque,
                speed - omega,
                omega,
                -self.m * self.g * self.l * np.sin(theta) - self.c * omega + torque + u[..., 1],
            ],
            axis=-1,
        )

    def pendulum(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The arm alone, driven by its torque."""
        theta, pa = x[..., 0], x[..., 1]
        omega = pa / (self.m * self.l**2)
        return np.stack([omega, -self.m * self.g * self.l * np.sin(theta) - self.c * omega + u[..., 0]], axis=-1)


def motor_arm_data(system: MotorShaftArm, N: int, T: int, dt: float, seed: int):
    """(states [N, T+1, 5], controls [N, T, 2]): the motor driven by a sine voltage, the arm by nothing."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-1, 1, (N, 5)) * np.array([0.3, 0.1, 0.3, 1.0, 0.05])
    u = sine_forces(rng, N, T, dt, [0], 2) * 3.0
    return simulate(system.field, x0, u, dt), u


def arm_data(system: MotorShaftArm, N: int, T: int, dt: float, seed: int):
    """(states [N, T+1, 2], controls [N, T, 1]): the arm alone under a sine torque."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-1, 1, (N, 2)) * np.array([1.0, 0.05])
    u = sine_forces(rng, N, T, dt, [0], 1) * 0.5
    return simulate(system.pendulum, x0, u, dt), u


@dataclasses.dataclass(frozen=True)
class MassChain:
    """Spring-mass-dampers (dq, p) in a chain, the paper's coupling: part i+1's spring pulls on
    part i's mass (C[p_i, dq_{i+1}] = 1). Each part: H = k dq^2/2 + p^2/2m, friction b v^3
    (the kind's cubic law). Inputs: a force on each mass."""

    masses: tuple[float, ...]
    springs: tuple[float, ...]
    frictions: tuple[float, ...]

    def spec(self, i: int) -> str:
        return f"spring-mass-damper:m={self.masses[i]},k={self.springs[i]},b={self.frictions[i]}"

    def file(self, learned: int, model: str | None = None) -> str:
        """The system file: every part known but ``learned`` (a model = ``model``, or nothing: to learn)."""
        text = ""
        for i in range(len(self.masses)):
            own = f'model = "{model}"\n' if i == learned and model else "" if i == learned else "known = true\n"
            text += f'[[part]]\nname = "m{i}"\nspec = "{self.spec(i)}"\n{own}'
        for i in range(len(self.masses) - 1):
            text += f'[[connect]]\na = "m{i}.p"\nb = "m{i + 1}.dq"\ngain = 1.0\n'
        return text

    def field(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        k, m, b = (np.asarray(v) for v in (self.springs, self.masses, self.frictions))
        dq, p = x[..., 0::2], x[..., 1::2]
        v = p / m
        ddq = v - np.concatenate([np.zeros_like(v[..., :1]), v[..., :-1]], axis=-1)
        pull = np.concatenate([k[1:] * dq[..., 1:], np.zeros_like(dq[..., :1])], axis=-1)
        dp = -k * dq - b * v**3 + pull + u
        return np.stack([ddq, dp], axis=-1).reshape(x.shape)

    def part_field(self, i: int):
        """Part i alone, under a force on its mass."""
        alone = MassChain((self.masses[i],), (self.springs[i],), (self.frictions[i],))
        return alone.field


def chain_data(chain: MassChain, N: int, T: int, dt: float, seed: int, forced: list[int]):
    rng = np.random.default_rng(seed)
    n = 2 * len(chain.masses)
    x0 = rng.uniform(-1, 1, (N, n))
    u = sine_forces(rng, N, T, dt, forced, len(chain.masses))
    return simulate(chain.field, x0, u, dt), u

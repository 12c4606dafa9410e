"""Plants written in Python for the tests and docs/PYTHON.md."""

import math

import numpy as np


class PaperPlant:
    """The paper's plant (81) with its disturbance, as plant-node's built-in model computes it,
    the state in a numpy array: ``x1(k+1) = 0.2 x1^2 x2 / (1 + x1^2) + 0.5 x2``,
    ``x2(k+1) = x1 / (1 + x1^2 + x2^2) + u + 0.2 sin(u) + D cos(0.01 k) cos(x1)``."""

    def __init__(self, scenario):
        plant = scenario.to_dict()["plant"]
        self.x = np.array(plant["x0"], dtype=np.float64)
        self.disturbance = plant["disturbance"]
        self.steps = []

    def output(self):
        return float(self.x[0])

    def state(self):
        return self.x

    def step(self, k, u):
        x1, x2 = float(self.x[0]), float(self.x[1])
        d = self.disturbance * math.cos(0.01 * k) * math.cos(x1)
        f1 = 0.2 * x1 * x1 * x2 / (1.0 + x1 * x1) + 0.5 * x2
        f2 = x1 / (1.0 + x1 * x1 + x2 * x2) + u + 0.2 * math.sin(u)
        self.x = np.array([f1, f2 + d])
        self.steps.append(k)


class DampedPendulum:
    """A damped pendulum, sampled, in the paper's pure-feedback class: the angle ``x1`` follows
    the (scaled) velocity ``x2`` and its own restoring term, the velocity decays, feels gravity
    and is driven by the torque ``u``:
    ``x1(k+1) = 0.3 sin(x1) + 0.6 x2``, ``x2(k+1) = -0.3 sin(x1) + 0.5 x2 + u + 0.1 sin(u)``
    (``df1/dx2 = 0.6``, ``df2/du`` in ``[0.9, 1.1]``)."""

    def __init__(self):
        self.x = [0.0, 0.0]

    def output(self):
        return self.x[0]

    def state(self):
        return self.x

    def step(self, k, u):
        x1, x2 = self.x
        self.x = [0.3 * math.sin(x1) + 0.6 * x2, -0.3 * math.sin(x1) + 0.5 * x2 + u + 0.1 * math.sin(u)]

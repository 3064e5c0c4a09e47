"""The Pololu 3pi replica in pymunk: a differential-drive disc on the floor plane.

SI units, top-down plane, no gravity. The chassis is a disc of 9.5 cm diameter and 135 g (the 3pi
is round; the paper's Tab. "robot" gives "9.5 x 9.5 cm", its bounding box), wheels 9 cm apart.

How it is driven: a DYNAMIC body whose linear and angular velocity are set from the wheel speeds
at every physics substep, then ``space.step``. A kinematic body would be simpler but pymunk never
lets a kinematic body collide with static shapes, so it would pass through any wall a track adds;
a dynamic body with set velocities has its penetration resolved by the solver at every substep and
cannot tunnel as long as it moves less than its radius per substep (at most 2 mm here, against
47.5 mm). Forces, friction and the caster are not modelled: the wheels do not slip.

Speed: the substep loop calls chipmunk's C functions (``pymunk._chipmunk.lib``) directly. pymunk's
Python wrappers (``Body.velocity``, ``Space.step``) cost about 3 us a substep more and only add
bookkeeping this space never needs (no shapes are added or removed while stepping, no post-step
callbacks); the physics is the same. ``Space.step`` is called once at construction so that
pymunk's own mass/moment check of the body still runs.

Teardown: the shape and the body are taken out of the space (shape first) as soon as the Robot
is closed or unreachable, while all three are alive, and only then are they let go. pymunk frees
each of them with its own finaliser, and those finalisers are not safe against each other: the
Space's finaliser collects raw pointers to its shapes and bodies and removes them one C call at a
time, so a garbage collection that lands in between (on another thread while a C call has
released the GIL, or on this one at an allocation inside the finaliser) frees the Body or the
Shape under it and Chipmunk aborts the process ("Cannot remove a body that was not added to the
space", or a segfault). The Body and the Shape always die in the cyclic GC (each references
itself through its cffi handle) while the Space dies by reference count, so that ordering is
the normal case, not an exotic one. Once nothing is attached, every finaliser finds nothing to
remove and they can run in any order, on any thread.
"""

from __future__ import annotations

import math
import weakref
from typing import Any, NoReturn

import pymunk
from pymunk._chipmunk import lib as _cp

from services.common.statefile import expect_dict, expect_floats

MASS = 0.135
"""kg"""
CHASSIS_RADIUS = 0.0475
"""metres (9.5 cm diameter)"""
WHEEL_SEPARATION = 0.09
"""metres between the wheel contact points"""
WHEEL_RADIUS = 0.0155
"""metres (documentation only: commands are wheel surface speeds in m/s)"""


class Robot:
    """The robot's body in its own pymunk space."""

    def __init__(self) -> None:
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        moment = pymunk.moment_for_circle(MASS, 0.0, CHASSIS_RADIUS)
        self.body = pymunk.Body(MASS, moment, body_type=pymunk.Body.DYNAMIC)
        self.shape = pymunk.Circle(self.body, CHASSIS_RADIUS)
        self.space.add(self.body, self.shape)
        self.space.step(1e-9)  # runs pymunk's body validation once (see the module doc)
        self._body_ptr = self.body._body
        self._space_ptr = self.space._space
        # Holds the three pymunk objects until the Robot dies or closes, then detaches them (see
        # the module doc). Not at exit: a daemon thread could still be stepping this space then.
        self._detach = weakref.finalize(self, _detach, self.space, self.body, self.shape)
        self._detach.atexit = False

    def close(self) -> None:
        """Detach the body and its shape from the space now (idempotent).

        Do not use the robot afterwards (``drive`` and ``pose`` raise). Dropping the last
        reference to a Robot does the same, so this is only needed for a set teardown point.
        """
        self._detach()
        self._body_ptr = self._space_ptr = None

    def __reduce_ex__(self, protocol: object) -> NoReturn:
        # A copy would share this space, body and shape, and whichever copy died first would
        # detach them under the other. Checkpoints store the state instead (:meth:`state`).
        raise TypeError("a Robot cannot be copied or pickled; Robot.state() gives its state")

    def state(self) -> dict[str, Any]:
        """The body's pose and velocities, as plain data (all a step reads of the space: the
        body is alone in it, so nothing else carries over from one step to the next)."""
        b = self.body
        return {
            "position": tuple(b.position),
            "angle": b.angle,
            "velocity": tuple(b.velocity),
            "angular_velocity": b.angular_velocity,
        }

    def restore(self, state: Any) -> None:
        """Put the body in a :meth:`state` (checked: finite floats).

        :raises ValueError: malformed state.
        """
        names = ("position", "angle", "velocity", "angular_velocity")
        expect_dict(state, names, "robot")
        x, y = expect_floats(state["position"], 2, "robot.position")
        (angle,) = expect_floats(state["angle"], 1, "robot.angle")
        vx, vy = expect_floats(state["velocity"], 2, "robot.velocity")
        (omega,) = expect_floats(state["angular_velocity"], 1, "robot.angular_velocity")
        self.place(x, y, angle)
        self.body.velocity = (vx, vy)
        self.body.angular_velocity = omega

    def place(self, x: float, y: float, theta: float) -> None:
        """Put the robot at a pose, at rest.

        :param x: axle centre, metres
        :param y: axle centre, metres
        :param theta: heading, radians
        """
        self.body.position = (x, y)
        self.body.angle = theta
        self.body.velocity = (0.0, 0.0)
        self.body.angular_velocity = 0.0
        self.space.reindex_shapes_for_body(self.body)

    def drive(self, left: list[float], right: list[float], dt: float) -> None:
        """Advance the physics by ``len(left)`` substeps of ``dt`` seconds.

        :param left: left wheel surface speed at each substep, m/s
        :param right: right wheel surface speed at each substep, m/s
        :param dt: substep length, seconds
        """
        body, space = self._body_ptr, self._space_ptr
        get_angle, set_vel, set_omega = (
            _cp.cpBodyGetAngle,
            _cp.cpBodySetVelocity,
            _cp.cpBodySetAngularVelocity,
        )
        step = _cp.cpSpaceStep
        cos, sin = math.cos, math.sin
        half_dt = 0.5 * dt
        for vl, vr in zip(left, right, strict=True):
            v = 0.5 * (vl + vr)
            omega = (vr - vl) / WHEEL_SEPARATION
            # Heading at mid-substep: second-order accurate arcs for the price of Euler.
            theta = get_angle(body) + omega * half_dt
            set_vel(body, (v * cos(theta), v * sin(theta)))
            set_omega(body, omega)
            step(space, dt)

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x, y, theta) of the axle centre, metres and radians."""
        p = _cp.cpBodyGetPosition(self._body_ptr)
        return p.x, p.y, _cp.cpBodyGetAngle(self._body_ptr)


def _detach(space: pymunk.Space, body: pymunk.Body, shape: pymunk.Shape) -> None:
    """Take the shape, then the body, out of the space (a Robot's finaliser: must not hold it)."""
    space.remove(shape, body)

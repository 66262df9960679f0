"""The contact model: one place for how the fingers, the object and the bin touch.

Read by :mod:`~nonprehensile_gym.arena` (solver options, bin planes),
:mod:`~nonprehensile_gym.gripper` (fingers), :mod:`~nonprehensile_gym.objects.mjcf` (the
object's collision parts) and :mod:`~nonprehensile_gym.objects.stable_poses` (the drop
floor, so that the 6D goals are resting poses under exactly the environment's contact).

Why not MuJoCo's defaults, nor HACMan's values. MuJoCo's contact is a soft constraint whose
reference acceleration is a spring-damper in the penetration r: a_ref = -b v - k r. At rest
under a push it balances when k r ~ (1 - d) / d * F / m_eff (d the impedance, ``solimp``):
for a given force the penetration grows as the effective mass shrinks. The default
(``solref = (0.02, 1)``: k ~ 2,800 (m/s^2)/m, d = 0.9-0.95) is made for kilogram bodies; the
objects weigh 0.4-80 g and the gripper presses with up to 20 N, up to 5,000 times an
object's weight. Measured before this module (``benchmarks/primitive.py`` and the press
test of ``tests/test_contact.py``): a full 20 N press sank the finger 10-12 mm into a
0.4-2 g object and the object 4-7 mm into the floor (24 mm finger sink with HACMan's finger
friction 3 under the pyramidal cone), and pressed light objects squirted out sideways. Here
every collision geom has one *direct* stiffness and damping (MuJoCo's ``solref =
(-stiffness, -damping)`` form, stated in physical units rather than as a time constant, and
not clamped by MuJoCo) as stiff as the timestep allows, and a constant impedance of 0.99.
Every geom has the same values, so MuJoCo's per-pair mixing (``solmix``) cannot pick
anything else and no ``priority`` is needed (HACMan gave the bin priority 1 with solref
(0.01, 1) and the objects (0.001, 1), which MuJoCo clamps to two timesteps anyway).

What stays a fact of the task (``constants.py``, docs/reference.md "The scene"): the 2 ms
timestep, object-bin friction (0.5, 0.005, 0.0001) with condim 4, the 50 kg/m^3 density.
What differs from HACMan, and why: see each constant.
"""

from __future__ import annotations

import math

from nonprehensile_gym.constants import TIMESTEP

INTEGRATOR = "implicit"
"""MuJoCo integrator. Its default, semi-implicit Euler, integrates the gyroscopic force
omega x (I omega) explicitly, which is unstable once a body spins fast about an axis of
small inertia: the thin objects (the marker's axial inertia is 1/24 of its transverse one)
roll at hundreds of rad/s after a squirting push, and explicit Euler then amplifies the
tumble every step (measured: a free marker at 300 rad/s about its axis with a 5 rad/s tumble
gains 4,860 times its energy in 0.1 s and raises mjWARN_BADQACC; under ``implicit`` it keeps
it within 1 %). ``implicit`` differentiates the Coriolis and centrifugal forces, and the
actuators' damping, into the velocity update, which removes the cause; docs/design.md,
"No divergence", has the before and after. A resting pose is the same under every
integrator, so the stable poses (dropped under Euler) stay valid goals."""

CONE = "elliptic"
"""MuJoCo friction cone. HACMan used the default pyramidal cone. Measured here, the
pyramidal cone with a high finger friction lets the finger sink centimetres into a
gram-scale object (its regularised pyramid edges act like a soft normal), while the
elliptic cone keeps the normal stiff; a wall pry-up was only ever seen with it."""

NOSLIP_ITERATIONS = 0
"""Noslip solver iterations (HACMan: 20). Measured with the elliptic cone and finger
friction 3, 10 iterations changed no rate beyond noise and 3 of 352 press-drag pokes still
diverged; it costs solver time on every step."""

CONTACT_STIFFNESS = 1.0 / (2.0 * TIMESTEP) ** 2
"""Direct contact stiffness, (m/s^2) per m of penetration (``-solref[0]``): 62,500 at the
2 ms timestep, i.e. a contact time constant of two timesteps, the stiffest MuJoCo resolves
safely (its ``timeconst >= 2 timestep`` rule, which it does not enforce for direct values).
Measured: 2e4 let a full press squeeze the 0.4 g marker out and sink it 3-5 mm into the
floor; 1e5 holds the press to 0.9 mm but shook (launches to 1.7 m/s, 66 of 704 random
pokes beyond 2 mm or 1 m/s); 2e5 and 3e5 diverge. At 62,500 a full 20 N press on the marker
sinks 1.1 mm into it and 1.4 mm into the floor."""

CONTACT_DAMPING = 2.0 * math.sqrt(CONTACT_STIFFNESS)
"""Direct contact damping, (m/s^2) per m/s (``-solref[1]``): critical for the stiffness, so
a contact neither bounces nor launches a light object (500 at the chosen stiffness)."""

SOLREF = (-CONTACT_STIFFNESS, -CONTACT_DAMPING)
"""MuJoCo ``solref`` of every collision geom (negative: direct stiffness and damping)."""

SOLIMP = (0.99, 0.99, 0.001, 0.5, 2.0)
"""MuJoCo ``solimp`` of every collision geom: constant impedance 0.99 (MuJoCo's default
0.9-0.95 leaves 5-10 % of every contact force to the soft regulariser); width 1 mm,
midpoint and power MuJoCo's defaults. HACMan's objects had 0.998: measured here, 0.998 and
0.999 made impacts worse (object-floor transients to 10-13 mm in random pokes)."""

FINGER_FRICTION = (1.5, 0.005, 0.0001)
"""Finger friction (sliding, torsional, rolling); MuJoCo takes the larger of the two geoms'
values, so this is the finger-object friction. HACMan's fingers had 3. A finger that
presses on an object's top edge and drags can only tip it over its far edge if the
friction beats the object's width-to-height ratio (about 1 for the cube), so 0.8 could
hardly ever turn the cube. Measured (stiff elliptic contact): 1.5 tips the cube in 7 % of
press-and-drag pokes (0.8: 2 % before); 3 made the elliptic solver diverge (press-and-drag
pokes reaching 7e4 m/s) and, under the pyramidal cone, sank the finger 13-14 mm."""

r"""From a wheel-hub transducer to the contact patch: the wheel below the hub added.

A hub transducer sits between the knuckle and the wheel: it measures the force the
wheel puts on the knuckle, which is the tyre's contact force less the weight and the
inertia of the wheel below it (Newton's second law on the wheel body, mass
:math:`m_w` = :attr:`aptlab.facility.Facility.wheel_mass_kg`):

.. math::

    F_{z,c} = F_{z,h} + m_w (g + a_z), \qquad F_{y,c} = F_{y,h} + m_w \, \omega^2 r_w,
    \qquad F_{x,c} = F_{x,h}, \qquad M_{z,c} = M_{z,h}

with :math:`a_z` the hub's own vertical acceleration (``az_mps2``), :math:`\omega` the
shaft speed and :math:`r_w` the wheel path's radius: the wheel centre runs on a circle,
so its lateral acceleration towards the shaft (+y, ISO 8855 with travel
counter-clockwise) is centripetal, in closed form. The hub gives no horizontal
acceleration, so the wheel's longitudinal and lateral vibration stay in fx and fy. On
the twin's noise-free hub signals (ISO 8608 class C, 20 km/h, 1 deg sideslip, the
reference rig, tests/test_hubload.py) fz is recovered to rounding (1e-12 N); fy's
mean error falls from -640 / -780 N (inner / outer wheel) to 0.5 N, with 150-230 N
RMS of lateral vibration left; fx keeps 40-50 N RMS of longitudinal inertia.

Used alike by damage (``--source hub``), compare, the fusion's sensors baseline and the
recording: one place says what a hub's load on the pavement is.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from aptlab.facility import Facility
from aptlab.runlog import SHAFT_STATE, SIDES, RunLog, Topic, hub_topic
from aptlab.units import G_MPS2


def contact_from_hub(hub: Topic, facility: Facility, side: str,
                     shaft: Topic | None = None) -> Topic:
    """The contact-patch forces [N] (and aligning moment [N m]) under one hub transducer.

    ``hub`` holds the hub's fields (fx_N, fy_N, fz_N, mz_Nm, az_mps2, whichever it has);
    ``side`` is its wheel (left: inner path); ``shaft`` the run's ``/shaft/state`` (its
    speed gives the centripetal term; without it fy is the hub's). Without ``az_mps2`` the
    wheel's weight alone is added to fz.
    """
    m_w = facility.wheel_mass_kg
    g = facility.geometry
    radius = g.inner_path_radius_m if side == SIDES[0] else g.outer_path_radius_m
    fields: dict[str, np.ndarray] = {}
    if "fx_N" in hub.fields:
        fields["fx_N"] = np.asarray(hub.fields["fx_N"], dtype=float)
    if "fy_N" in hub.fields:
        fy = np.asarray(hub.fields["fy_N"], dtype=float)
        if shaft is not None and len(shaft) and "speed_radps" in shaft.fields:
            omega = np.interp(hub.t_ns, shaft.t_ns, shaft.fields["speed_radps"])
            fy = fy + m_w * omega**2 * radius
        fields["fy_N"] = fy
    if "fz_N" in hub.fields:
        az = np.asarray(hub.fields["az_mps2"], dtype=float) if "az_mps2" in hub.fields else 0.0
        fields["fz_N"] = np.asarray(hub.fields["fz_N"], dtype=float) + m_w * (G_MPS2 + az)
    if "mz_Nm" in hub.fields:
        fields["mz_Nm"] = np.asarray(hub.fields["mz_Nm"], dtype=float)
    return Topic(hub.name, hub.t_ns, fields)


def hub_contact_topics(runlog: RunLog | Mapping[str, Topic], facility: Facility) -> dict[str, Topic]:
    """The run log's topics (a RunLog or a mapping of them) with every hub topic turned into
    its contact-patch forces, under the hub topic's name (:func:`contact_from_hub`)."""
    topics = dict(getattr(runlog, "topics", runlog))
    shaft = topics.get(SHAFT_STATE)
    for i in range(1, facility.geometry.n_trolleys + 1):
        for side in SIDES:
            name = hub_topic(i, side)
            if name in topics:
                topics[name] = contact_from_hub(topics[name], facility, side, shaft)
    return topics

"""Robustness (issue 14): with the gains unchanged, the default law stays certified and free of limit
cycles on the plants that differ from the nominal one as real machines do (plant_emulator.variants:
payload +-50 %, seals new and worn, supply -20 %, oil at 20 and 60 C). The controller's config (its
mass, areas, feed-forward) stays nominal: it does not know the machine changed."""

from __future__ import annotations

import pytest

from daemon.config import load_config
from daemon.control.certificate import plant_params_for
from daemon.control.gains import control_gains
from daemon.experiments.limit_cycle import certify
from plant_emulator.variants import robustness_variants

CFG = load_config()
VARIANTS = robustness_variants(plant_params_for(CFG))


@pytest.mark.parametrize("variant", VARIANTS, ids=[v.name for v in VARIANTS])
def test_default_law_is_certified_on_every_plant_variant(variant):
    kind = CFG.axes["x"].controller.kind
    for name, axis in CFG.axes.items():
        cert = certify(CFG, name, control_gains(axis, kind, CFG.sample_period_s), plant_set=variant.plant_set,
                       with_margins=False)
        w = cert.worst
        assert cert.linear_ok, (f"{variant.name} ({variant.source}): {name} worst |z| {w.radius:.4f} at "
                                f"{w.velocity_m_per_s:+.2f} m/s, x {w.position_m:.3f} m, delay {w.delay_samples}")
        assert cert.ripple is not None and cert.ripple.settled, (variant.name, name, cert.ripple)

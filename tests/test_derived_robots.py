"""benchmarks/derived_robots.py: ``--derive`` robots for probes (a base profile with settings changed)."""

import sys
from pathlib import Path

from bullet_transfer.config.load import load_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from derived_robots import with_derived  # noqa: E402


def test_a_list_value_keeps_its_commas_and_the_other_settings_apply():
    """``sensor.bias=[0.2, 0.8]`` is one setting, not two: only commas outside brackets split."""
    base = load_config("husky_grid")
    cfg = with_derived(base, ["h28=husky_new:sensor.bias=[0.2, 0.8],actuator.max_speed=2.0",
                              "g14=diff_weak:actuator.gain=1.4"])
    h28, g14 = cfg.profile("h28"), cfg.profile("g14")
    assert h28.sensor.bias == (0.2, 0.8) and h28.actuator.max_speed == 2.0
    assert h28.body == base.profile("husky_new").body and h28.sensor.covariance == base.profile("husky_new").sensor.covariance
    assert g14.actuator.gain == 1.4 and g14.sensor == base.profile("diff_weak").sensor
    assert cfg.pretrain_profiles == base.pretrain_profiles  # the grid is untouched

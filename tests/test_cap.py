"""The velocity cap type (ballbeam_mjx/cap.py): every spelling of a cap to one value, its
traced bound, its row label and its file slug; the command line parses to it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballbeam_mjx import cap
from ballbeam_mjx.cap import CapError, VelocityCap
from ballbeam_mjx.config import ConfigError, TaskConfig, apply_overrides


@pytest.mark.parametrize("spelling", [None, math.inf, np.inf, np.float32(np.inf), "none",
                                      "None", "null", "inf", " INF ", VelocityCap(None)])
def test_every_spelling_of_no_cap(spelling):
    c = VelocityCap.parse(spelling)
    assert c.value is None and c.limit == math.inf
    assert (c.label, c.slug) == ("no cap", "nocap")


@pytest.mark.parametrize("spelling", [0.3, "0.3", np.float32(0.3).item(), np.float64(0.3), " 0.3"])
def test_a_number(spelling):
    c = VelocityCap.parse(spelling)
    assert c.value == pytest.approx(0.3) and c.limit == c.value
    assert (c.label, c.slug) == ("v_max 0.3", "vmax0.3")


def test_labels_and_slugs_as_the_committed_rows_and_files_spell_them():
    assert [VelocityCap.parse(v).label for v in (0.1, 0.5, 1, None)] == [
        "v_max 0.1", "v_max 0.5", "v_max 1", "no cap"]
    assert [VelocityCap.parse(v).slug for v in (0.1, 0.5, None)] == ["vmax0.1", "vmax0.5", "nocap"]
    # round trip: the config form parses back to the same cap
    for v in (0.1, 0.3, None):
        assert VelocityCap.parse(VelocityCap.parse(v).value) == VelocityCap.parse(v)
    np.testing.assert_array_equal(cap.limits([0.1, None, "inf"]),
                                  np.asarray([0.1, np.inf, np.inf], np.float32))
    assert cap.value("none") is None and cap.value("0.5") == 0.5


@pytest.mark.parametrize("bad", [0, -0.1, "-0.1", "fast", math.nan, -math.inf, True, "0"])
def test_not_a_cap(bad):
    with pytest.raises(CapError, match="invalid cap"):
        VelocityCap.parse(bad)


def test_configs_take_every_spelling_and_reject_the_rest():
    for text, want in (("none", None), ("inf", None), ("null", None), ("0.3", 0.3)):
        assert apply_overrides(TaskConfig(), [f"v_max={text}"]).v_max == want
    with pytest.raises(ConfigError, match="v_max"):
        apply_overrides(TaskConfig(), ["v_max=fast"])
    from ballbeam_mjx.config import PhysicsConfig
    with pytest.raises(ConfigError, match="task.v_max"):
        TaskConfig(v_max=-1.0).validate(PhysicsConfig())


def test_the_command_line_decides_the_cap_from_the_parsed_values():
    """--v-max, else --set task.v_max, else the command's default (an RL job's: the RL
    row's); no string of --set is scanned for it."""
    from ballbeam_mjx import cli
    from ballbeam_mjx.constants import RL_V_MAX
    parse = lambda *a: (lambda args: (cli._settings(args), args))(cli.build_parser().parse_args(["train", *a]))
    s, args = parse()
    assert cli.cap_of(args) is None and cli._rl_cap(args) == RL_V_MAX and s.task.v_max == TaskConfig().v_max
    s, args = parse("--set", "task.v_max=inf")
    assert cli.cap_of(args) == VelocityCap(None) and cli._rl_cap(args) is None and s.task.v_max is None
    s, args = parse("--v-max", "0.3", "--set", "task.v_max=none")
    assert cli._rl_cap(args) == 0.3 and s.task.v_max == 0.3
    s, args = parse("--set", "train.num_envs=8")
    assert [str(o) for o in cli.train_overrides(args)] == ["num_envs=8"] and cli.cap_of(args) is None
    assert not hasattr(args, "cap") and not hasattr(args, "train_overrides")  # args only read

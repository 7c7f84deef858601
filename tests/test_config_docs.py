"""Every config field has a doc, read from its source, and ``--set help`` lists them all;
committed-file paths are named once (paths.py); stock Brax PPO's defaults are RPO's."""

from __future__ import annotations

import dataclasses
from typing import Optional

from ballbeam_mjx import cli, config, paths, rpo
from ballbeam_mjx.experiments import brax_ppo


@dataclasses.dataclass(frozen=True)
class Toy:
    a: int = 1  # on its line
    # above it,
    # over two lines
    b: Optional[float] = dataclasses.field(default=None,
                                           metadata={})
    c: str = "x"
    d: tuple = ()  # its own, though a block precedes
    # a block comment that a field with its own doc does not take


def test_field_docs_read_the_line_or_the_block_above():
    assert config.field_docs(Toy) == {"a": "on its line", "b": "above it, over two lines",
                                      "c": "", "d": "its own, though a block precedes"}


def test_set_help_lists_every_field_of_every_section_with_a_doc(capsys):
    """``train --set help``: exit 0 and one line per section.field ``--set`` reaches (the
    fields of cli.Settings' sections and of TrainConfig, read from the dataclasses), each
    with its default and a non-empty doc; brax-ppo's train section is BraxPPOConfig's."""
    for command, train in (("train", rpo.TrainConfig), ("brax-ppo", brax_ppo.BraxPPOConfig)):
        assert cli.main([command, "--set", "help"]) == 0
        lines = capsys.readouterr().out.splitlines()
        listed = {line.split(" = ")[0]: line.split("  # ", 1)[1] for line in lines}
        sections = {f.name: type(f.default) for f in dataclasses.fields(cli.Settings)}
        sections["train"] = train
        want = [f"{name}.{f.name}" for name, cls in sections.items() for f in dataclasses.fields(cls)]
        assert list(listed) == want and len(sections) >= 6
        empty = [k for k, doc in listed.items() if not doc.strip()]
        assert not empty, empty
        assert f"train.num_envs = {train().num_envs}" in "\n".join(lines)


def test_brax_ppo_defaults_are_rpos_and_paths_are_one_table():
    """The stock trainer's hyperparameters follow TrainConfig's (one unroll per env per
    step); every committed file's path is under the repository, named in paths.py."""
    b, r = brax_ppo.BraxPPOConfig(), rpo.TrainConfig()
    assert (b.num_envs, b.unroll_length, b.num_minibatches, b.num_updates_per_batch) == \
        (r.num_envs, r.unroll_length, r.num_minibatches, r.num_epochs)
    assert b.batch_size * b.num_minibatches == r.num_envs
    assert b.num_timesteps == r.num_iterations * r.steps_per_iteration
    for name in ("learning_rate", "entropy_cost", "discounting", "gae_lambda",
                 "clipping_epsilon", "reward_scaling", "max_grad_norm", "init_noise_std",
                 "hidden", "num_seeds", "seed"):
        assert getattr(b, name) == getattr(r, name), name
    from ballbeam_mjx import results
    from ballbeam_mjx.design import lqr_design, pid_search, sensor_noise
    assert (results.RESULTS_DIR, results.POLICY_DIR, pid_search.GAINS_PATH, lqr_design.GAINS_PATH,
            sensor_noise.FILTERED_GAINS_PATH) == (paths.RESULTS_DIR, paths.POLICY_DIR,
                                                  paths.PID_GAINS, paths.LQR_GAINS,
                                                  paths.PID_FILTERED_GAINS)
    for p in (paths.PID_GAINS, paths.LQR_GAINS, paths.RL_POLICY):  # committed today
        assert p.is_file() and p.is_relative_to(paths.REPO_ROOT), p

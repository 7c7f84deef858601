"""PERF.md's profile table is rendered from the committed bench file, never typed in."""

import json
import re

from ballbeam_mjx import results
from ballbeam_mjx.experiments import profile

PERF = results.RESULTS_DIR / "PERF.md"


def test_perf_profile_tables_are_the_bench_files():
    """The blocks between the profile markers equal profile.table_md of the H100 and the
    H200 bench file; a number edited by hand in either fails here."""
    for marker, name in (("profile", "bench_nvidia_h100_80gb_hbm3.json"),
                         ("profile-h200", "bench_nvidia_h200.json")):
        doc = json.loads((results.RESULTS_DIR / name).read_text())
        block = re.search(rf"<!-- {marker}:start -->\n(.*?)\n<!-- {marker}:end -->",
                          PERF.read_text(), re.S)
        assert block, f"PERF.md has no {marker} block"
        assert block.group(1) == profile.table_md(doc)


def test_profile_table_reads_every_phase_and_the_update_share():
    """Rows from two phases both appear, and the update share is 1 - one-minibatch/full."""
    def row(limits, eval_s):
        size = {"num_envs": 10, "step_s": 1e-3, "steps_per_s": 1e4, "kernels_per_step": 5.0,
                "busy_fraction": 0.5}
        return {"solver_limits": limits, "sizes": {"10": size}, "eval_s": eval_s,
                "eval_first_call_s": 12.0,
                "training": {"full": {"call_s": 4.0, "env_steps_per_s": 1e6, "first_call_s": 30.0},
                             "one_minibatch": {"call_s": 1.0, "env_steps_per_s": 4e6}}}
    doc = {"phases": {"a": {"profile": [row([4, 4, False], 1.5)]},
                      "b": {"profile": [row([1, 1, True], 0.5)]}}}
    lines = profile.table_md(doc).splitlines()[2:]
    assert [ln.split(" (")[0] for ln in lines] == ["| 4/4", "| 1/1 unrolled"]
    assert all(ln.endswith("| 1.00M (4.00M); 75% | 12.0 s / 30.0 s |") for ln in lines)


def test_perf_fidelity_table_is_the_result_files():
    from ballbeam_mjx.experiments import fidelity
    doc = json.loads((results.RESULTS_DIR / "solver_fidelity.json").read_text())
    block = re.search(r"<!-- fidelity:start -->\n(.*?)\n<!-- fidelity:end -->",
                      PERF.read_text(), re.S)
    assert block, "PERF.md has no fidelity block"
    assert block.group(1) == fidelity.table_md(doc)
    # The straight-line Cholesky's run, not yet the default (PERF.md says why).
    pending = json.loads((results.REPO_ROOT / "experiments" / "logs" /
                          "solver_fidelity_1x1us_h100_b97a5a0.json").read_text())
    assert _block("fidelity-1x1us") == fidelity.table_md(pending)
    assert pending["chosen"] != doc["chosen"]


def _block(name: str) -> str:
    block = re.search(rf"<!-- {name}:start -->\n(.*?)\n<!-- {name}:end -->", PERF.read_text(), re.S)
    assert block, f"PERF.md has no {name} block"
    return block.group(1)


def test_perf_time_to_solve_table_is_the_bench_files():
    from ballbeam_mjx.experiments import bench
    docs = [json.loads((results.RESULTS_DIR / f).read_text())
            for f in ("bench_nvidia_h200.json", "bench_nvidia_h100_80gb_hbm3.json")]
    assert _block("solve") == bench.solve_table_md(docs)


def test_perf_sweep_tables_are_the_sweep_file():
    from ballbeam_mjx.experiments import sweep
    doc = json.loads((results.RESULTS_DIR / "preset_sweep.json").read_text())
    for preset in ("gpu", "cpu"):
        assert _block(f"sweep-{preset}") == sweep.table_md(doc, preset)


def test_time_to_solve_rows_name_the_xla_options_they_ran_under():
    """A run under XLA flags that change its speed is told apart from one under XLA's
    defaults in the solve table (the bench records XLA_FLAGS in its provenance)."""
    from ballbeam_mjx.experiments import bench
    doc = json.loads((results.RESULTS_DIR / "bench_nvidia_h100_80gb_hbm3.json").read_text())
    rows = {}
    for flags in (None, "--xla_gpu_autotune_level=0",
                  "--xla_gpu_enable_command_buffer= --xla_gpu_autotune_level=2"):
        phase = json.loads(json.dumps(doc["phases"]["solve_cold_programs"]))
        phase["provenance"]["xla_flags"] = flags
        md = bench.solve_table_md([{"device": doc["device"], "phases": {"p": phase}}])
        rows[flags] = md.splitlines()[2].split(" | ")[4]
    assert rows == {None: "XLA's defaults",
                    "--xla_gpu_autotune_level=0": "autotune level 0",
                    "--xla_gpu_enable_command_buffer= --xla_gpu_autotune_level=2":
                        "command buffers off, autotune level 2"}


def test_perf_paper_chain_is_the_record():
    """The longest chain of phases in PERF.md's paper section is paper.chain_md of the
    record its phase table comes from."""
    from ballbeam_mjx.experiments import paper
    doc = json.loads((results.RESULTS_DIR / "paper_nvidia_h100_80gb_hbm3.json").read_text())
    assert _block("paper-chain") == paper.chain_md(doc, paper.PHASES["gpu"])

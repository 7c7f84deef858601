"""Export a trained policy for deployment: ONNX, and a plain .npz with a numpy reference.

The deployed policy is the deterministic one the evaluation uses (rpo.make_policy_controller):

    x      = (obs * obs_mask)[obs_indices]           # the actor's inputs (observation.actor_input)
    x      = (x - obs_mean) / obs_std                # Brax running_statistics.normalize
    h      = swish(x @ W_i + b_i)  for hidden layers # Brax MLP (rpo.network_factory's)
    loc    = h @ W_last + b_last                     # the mean half of the tanh-normal head
    action = a_max * tanh(loc)                       # NormalTanhDistribution.mode, scaled

Both files take the WHOLE observation vector (observation.NAMES order: e, de, dde, v_b,
theta, omega, v_rz, a_prev; the .npz holds the names) so a deployment feeds the same vector
whatever subset the policy was trained on; the mask and indices inside do the selection.

Why the ONNX graph is written with onnx.helper and not traced by jax2onnx: jax2onnx 0.14 to
0.17.1 require orbax-checkpoint<0.11.37 (this project runs 0.12.13); 0.13.0 exports this
policy correctly under jax 0.9.2 but logs two tracebacks per export (it expects
jax.lax.linalg.ormqr_p, which jax 0.9.2 lacks) and pulls in 21 packages (huggingface_hub,
netron, equinox, ...). The graph here is seven kinds of standard op, opset 17, IR 8, so older
runtimes on a robot read it too; tests/test_export.py holds it to the JAX policy.
"""

from __future__ import annotations

import argparse
import io
import time
from pathlib import Path

import jax
import numpy as np

from . import observation, results
from .config import ConfigError, shown
from .policy import load_policy
from .rpo import ACTIVATION  # the networks' (rpo.network_factory); numpy_policy and the graph: swish

DEFAULT_OUT_DIR = Path("runs") / "export"
ONNX_OPSET = 17  # with IR version 8: readable by onnxruntime >= 1.11 and most embedded runtimes
ONNX_IR_VERSION = 8
CHECK_TOL = 1e-6  # max |action| difference accepted between JAX, numpy and ONNX Runtime


def default_policy_path() -> Path:
    return results.POLICY_DIR / "rl_full.msgpack"


# ---- the reference inference: copy this function, it needs numpy only --------------------
def numpy_policy(p, obs):
    """Action of the exported policy for whole observation vectors ([SIZE] or [N, SIZE],
    SIZE = len(p["obs_names"])).

    ``p`` is the dict of the .npz (``dict(np.load(path))``). Returns [1] or [N, 1]."""
    x = np.asarray(obs, np.float32) * p["obs_mask"]
    x = (x[..., p["obs_indices"]] - p["obs_mean"]) / p["obs_std"]
    n = int(p["num_layers"])
    for i in range(n):
        x = x @ p[f"kernel_{i}"] + p[f"bias_{i}"]
        if i < n - 1:
            x = x * (0.5 * (1.0 + np.tanh(0.5 * x)))  # swish = x * sigmoid(x), no overflow
    return p["a_max"] * np.tanh(x)


# ---- from the trained parameters ----------------------------------------------------------
def policy_arrays(env, params) -> dict:
    """The npz dict of one seed's (normalizer, policy params, obs mask), as float32 numpy.

    The last layer's kernel keeps only the tanh-normal's mean half (the std half is unused
    by the deterministic policy)."""
    normalizer, policy, mask = params
    layers = policy["params"]
    names = sorted(layers, key=lambda k: int(k.split("_")[-1]))  # hidden_0, hidden_1, ...
    action_size = np.shape(layers[names[-1]]["bias"])[-1] // 2
    out = {
        "obs_mask": np.asarray(mask, np.float32),
        "obs_indices": np.asarray(env.obs_idx, np.int64),
        "obs_mean": np.asarray(normalizer.mean["state"], np.float32),
        "obs_std": np.asarray(normalizer.std["state"], np.float32),
        "a_max": np.asarray(env.cfg.task.a_max, np.float32),
        "num_layers": np.asarray(len(names), np.int64),
        "activation": np.asarray(ACTIVATION),
        "obs_names": np.asarray(observation.NAMES),
    }
    for i, name in enumerate(names):
        kernel = np.asarray(layers[name]["kernel"], np.float32)
        bias = np.asarray(layers[name]["bias"], np.float32)
        if i == len(names) - 1:
            kernel, bias = kernel[:, :action_size], bias[:action_size]
        out[f"kernel_{i}"], out[f"bias_{i}"] = kernel, bias
    return out


def jax_policy(controller, params):
    """The policy as the evaluation runs it: jitted, vmapped over [N, SIZE] -> [N]."""
    return jax.jit(jax.vmap(lambda o: controller.act(params, controller.init(params, o), o)[0]))


# ---- ONNX ---------------------------------------------------------------------------------
def onnx_model(p: dict, meta: dict | None = None):
    """An onnx.ModelProto: input "obs" float32 [N, SIZE], output "action" float32 [N, 1]."""
    # onnx only for the export command: not imported at every start of the CLI
    from onnx import TensorProto, checker, helper, numpy_helper
    const = ("obs_mask", "obs_indices", "obs_mean", "obs_std", "a_max")
    inits = [numpy_helper.from_array(np.asarray(p[k]), name=k) for k in const]
    node = helper.make_node
    nodes = [node("Mul", ["obs", "obs_mask"], ["masked"]),
             node("Gather", ["masked", "obs_indices"], ["selected"], axis=1),
             node("Sub", ["selected", "obs_mean"], ["centred"]),
             node("Div", ["centred", "obs_std"], ["h0"])]
    n, h = int(p["num_layers"]), "h0"
    for i in range(n):
        w, b, z = f"kernel_{i}", f"bias_{i}", f"z{i}"
        inits += [numpy_helper.from_array(p[w], name=w), numpy_helper.from_array(p[b], name=b)]
        nodes.append(node("Gemm", [h, w, b], [z]))
        if i < n - 1:  # swish
            nodes += [node("Sigmoid", [z], [f"s{i}"]), node("Mul", [z, f"s{i}"], [f"h{i + 1}"])]
            h = f"h{i + 1}"
    nodes += [node("Tanh", [f"z{n - 1}"], ["squashed"]),
              node("Mul", ["squashed", "a_max"], ["action"])]
    action_size = int(np.shape(p[f"bias_{n - 1}"])[0])
    graph = helper.make_graph(
        nodes, "ballbeam_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", observation.SIZE])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", action_size])],
        initializer=inits)
    model = helper.make_model(graph, producer_name="ballbeam_mjx",
                              opset_imports=[helper.make_opsetid("", ONNX_OPSET)])
    model.ir_version = ONNX_IR_VERSION
    props = {"obs_names": ",".join(observation.NAMES), **{k: str(v) for k, v in (meta or {}).items()}}
    helper.set_model_props(model, props)
    checker.check_model(model, full_check=True)
    return model


def onnx_policy(model_bytes: bytes):
    """An ONNX Runtime (CPU) session as a function [N, SIZE] -> [N, 1]."""
    import onnxruntime as ort  # only the export command needs it: not at every CLI start
    session = ort.InferenceSession(model_bytes, providers=["CPUExecutionProvider"])
    return lambda obs: session.run(["action"], {"obs": np.asarray(obs, np.float32)})[0]


# ---- the command --------------------------------------------------------------------------
def check_observations(p: dict, n: int = 512, seed: int = 0) -> np.ndarray:
    """[n, SIZE] float32 observations spread 3 training stds around the normaliser's mean
    (on the actor inputs; unused inputs random too, the mask must ignore them)."""
    rng = np.random.default_rng(seed)
    size = observation.SIZE
    mean, std = np.zeros(size, np.float32), np.full(size, 0.1, np.float32)
    mean[p["obs_indices"]], std[p["obs_indices"]] = p["obs_mean"], p["obs_std"]
    return (mean + 3.0 * std * rng.standard_normal((n, size))).astype(np.float32)


def export(policy_path: Path, seed_index: int = 0, out_dir: Path = DEFAULT_OUT_DIR) -> dict:
    """Write <stem>_seed<S>.onnx, .npz and .json into out_dir; check all three against JAX."""
    t0 = time.time()
    policy_path = Path(policy_path)
    env, controller, params, seeds, meta = load_policy(policy_path)
    if not 0 <= seed_index < len(seeds):
        raise ConfigError(f"--seed-index must be in [0, {len(seeds)}) for {policy_path.name} "
                          f"(seeds {seeds}), got {seed_index}")
    one = jax.tree_util.tree_map(lambda x: x[seed_index], params)
    p = policy_arrays(env, one)
    seed = seeds[seed_index]
    info = {"source": policy_path.name, "seed": seed, "obs": env.cfg.task.obs,
            "a_max": float(env.cfg.task.a_max)}
    model = onnx_model(p, info).SerializeToString()
    obs = check_observations(p)
    ref = np.asarray(jax_policy(controller, one)(obs))
    diff = {"numpy": float(np.abs(numpy_policy(p, obs)[:, 0] - ref).max()),
            "onnxruntime": float(np.abs(onnx_policy(model)(obs)[:, 0] - ref).max())}
    if max(diff.values()) > CHECK_TOL:
        raise RuntimeError(f"exported policy differs from the JAX policy: {diff}")
    stem = Path(out_dir) / f"{policy_path.stem}_seed{seed}"
    buf = io.BytesIO()
    np.savez(buf, **p)
    files = {"onnx": stem.with_suffix(".onnx"), "npz": stem.with_suffix(".npz"),
             "json": stem.with_suffix(".json")}
    summary = {**info, "seed_index": seed_index, "inputs": list(observation.NAMES),
               "onnx": {"input": f"obs [N, {observation.SIZE}] float32",
                        "output": "action [N, 1] float32",
                        "opset": ONNX_OPSET, "ir_version": ONNX_IR_VERSION},
               "max_abs_diff_vs_jax": diff, "checked_observations": len(obs),
               "files": {k: v.name for k, v in files.items()}}
    try:
        results.atomic_write_bytes(files["onnx"], model)
        results.atomic_write_bytes(files["npz"], buf.getvalue())
        summary["provenance"] = results.provenance(
            {"policy": str(policy_path), "seed_index": seed_index}, time.time() - t0, [seed])
        results.atomic_write_json(files["json"], summary)
    except OSError as err:
        raise ConfigError(f"cannot write into --out-dir {out_dir}: {err.strerror or err}") from err
    return {**summary, "paths": {k: str(v) for k, v in files.items()}}


def add_parser(sub, common) -> None:
    p = sub.add_parser("export", help="write a trained policy as ONNX and .npz (numpy reference "
                                      "inference in ballbeam_mjx/export.py), checked against JAX")
    common(p)
    p.add_argument("--policy", help="policy file (default experiments/results/policies/"
                                    "rl_full.msgpack, with its .json beside it)")
    p.add_argument("--seed-index", type=int, default=0,
                   help="which of the file's seeds to export (default 0)")
    p.add_argument("--out-dir", default=str(DEFAULT_OUT_DIR),
                   help=f"output folder (default {DEFAULT_OUT_DIR})")
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace, settings=None) -> None:
    """The policy's own config (its .json) defines it: the --set options do not apply."""
    policy = Path(args.policy) if args.policy else default_policy_path()
    out = export(policy, args.seed_index, Path(args.out_dir))
    d = out["max_abs_diff_vs_jax"]
    print(f"exported {out['source']} seed {out['seed']} ({out['obs']} obs, "
          f"a_max {out['a_max']:g}):")
    for kind in ("onnx", "npz", "json"):
        print(f"  {shown(out['paths'][kind])}")
    print(f"max |action - JAX action| on {out['checked_observations']} observations: "
          f"numpy {d['numpy']:.1e}, onnxruntime {d['onnxruntime']:.1e}")
    print(f"input obs [N, {observation.SIZE}] float32 ({', '.join(out['inputs'])}); output action [N, 1] float32")

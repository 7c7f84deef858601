"""Export a trained policy for deployment: ONNX, and a plain .npz with a numpy reference.

The deployed policy is the deterministic one the evaluation uses (rpo.make_policy_controller):

    x      = (obs * obs_mask)[..., obs_indices]      # the actor's inputs (observation.actor_input)
    x      = (x - obs_mean) / obs_std                # Brax running_statistics.normalize
    h      = swish(x @ W_i + b_i)  for hidden layers # Brax MLP (rpo.network_factory's)
    loc    = h @ W_last + b_last                     # the mean half of the tanh-normal head
    action = a_max * tanh(loc)                       # NormalTanhDistribution.mode, scaled

A policy file with actor heads (rpo.with_actor_heads) exports the head its run's flag picks:
the MLP as above; the linear head as one layer whose "squash" is a clip at +-LINEAR_EDGE
(tanh(atanh(clip(u))) is the clip); the RL-PID head as one layer on the raw [e, e', e'']
(obs_mean 0, obs_std 1) with the kernel (Kp dt / Ti, Kp, Kp Td / dt) / a_max, then tanh.

Both files take the WHOLE observation vector (observation.NAMES order: e, de, dde, v_b,
theta, omega, v_rz, a_prev; the .npz holds the names) so a deployment feeds the same vector
whatever subset the policy was trained on; the mask and indices inside do the selection.
A policy with memory (a [K, SIZE] mask, TrainConfig.history) takes the last K such vectors
[N, K, SIZE], newest first, every frame the first observation at an episode's start
(sensing.push and initial_frames): the deployment keeps the stack, the files stay stateless
(a stack whose mask shows one frame exports as a one-observation policy: _one_frame).
A policy trained through the PID filter (TrainConfig.obs_filter: Table V's noise-trained
actors) takes the filter's output in place of e, e', e'' (sensing.filtered_obs with its Tf,
Te and the task's dt, all three in the files as ``obs_filter``): the deployment runs the
filter, as it keeps a stack, and the files stay stateless.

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
import jax.numpy as jnp
import numpy as np

from . import observation, results, rpo
from .config import ConfigError, shown
from .observation import PID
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
    SIZE = len(p["obs_names"]); with memory, frame stacks [K, SIZE] or [N, K, SIZE]).

    ``p`` is the dict of the .npz (``dict(np.load(path))``). Returns [1] or [N, 1]."""
    x = (np.asarray(obs, np.float32) * p["obs_mask"])[..., p["obs_indices"]]
    if np.ndim(p["obs_mask"]) == 2:  # frames concatenated, newest first
        x = x.reshape(x.shape[:-2] + (-1,))
    x = (x - p["obs_mean"]) / p["obs_std"]
    n = int(p["num_layers"])
    for i in range(n):
        x = x @ p[f"kernel_{i}"] + p[f"bias_{i}"]
        if i < n - 1:
            x = x * (0.5 * (1.0 + np.tanh(0.5 * x)))  # swish = x * sigmoid(x), no overflow
    if str(p["squash"]) == "clip":
        return p["a_max"] * np.clip(x, -p["edge"], p["edge"])
    return p["a_max"] * np.tanh(x)


# ---- from the trained parameters ----------------------------------------------------------
def head_of(policy) -> str:
    """The actor head a run's flag picks: "mlp", "linear" or "pid" (rpo.with_actor_heads)."""
    for name in ("linear", "pid"):
        if f"use_{name}" in policy and float(policy[f"use_{name}"]) > 0.5:
            return name
    return "mlp"


def _mlp_layers(layers) -> list:
    """[(kernel, bias)] of a Brax MLP; the last keeps only the tanh-normal's mean half (the
    std half is unused by the deterministic policy)."""
    names = sorted(layers, key=lambda k: int(k.split("_")[-1]))  # hidden_0, hidden_1, ...
    out = [(layers[k]["kernel"], layers[k]["bias"]) for k in names]
    kernel, bias = out[-1]
    half = np.shape(bias)[-1] // 2
    return out[:-1] + [(np.asarray(kernel)[:, :half], np.asarray(bias)[:half])]


def _pid_layer(log_gains, n_inputs: int, dt: float, a_max: float):
    """The RL-PID head's law as one layer on the raw inputs (e, e', e'' first)."""
    kp, ti, td = (float(g) for g in rpo.pid_gains(log_gains))
    kernel = np.zeros((n_inputs, 1), np.float64)
    kernel[:PID.size, 0] = (kp * dt / ti, kp, kp * td / dt)
    return kernel / a_max, np.zeros(1)


def policy_arrays(env, params) -> dict:
    """The npz dict of one seed's (normalizer, policy params, obs mask), as float32 numpy:
    the layers of the head the run's flag picks (:func:`head_of`)."""
    normalizer, policy, mask = params
    head = head_of(policy)
    mean = np.asarray(normalizer.mean["state"], np.float32)
    std = np.asarray(normalizer.std["state"], np.float32)
    a_max = float(env.cfg.task.a_max)
    if head == "mlp":
        layers = _mlp_layers(policy["mlp"]["params"] if "mlp" in policy else policy["params"])
    elif head == "linear":
        layers = [(policy["linear"]["w"], policy["linear"]["b"])]
    else:  # the PID law reads the raw inputs: no normalisation
        layers = [_pid_layer(policy["pid"]["log_gains"], mean.size, env.cfg.task.dt, a_max)]
        mean, std = np.zeros_like(mean), np.ones_like(std)
    out = {
        "obs_mask": np.asarray(mask, np.float32),
        "obs_indices": np.asarray(env.obs_idx, np.int64),
        "obs_mean": mean, "obs_std": std,
        "a_max": np.asarray(a_max, np.float32),
        "num_layers": np.asarray(len(layers), np.int64),
        "activation": np.asarray(ACTIVATION),
        "squash": np.asarray("clip" if head == "linear" else "tanh"),
        "edge": np.asarray(rpo.LINEAR_EDGE, np.float32),
        "head": np.asarray(head),
        "obs_names": np.asarray(observation.NAMES),
    }
    for i, (kernel, bias) in enumerate(layers):
        out[f"kernel_{i}"] = np.asarray(kernel, np.float32)
        out[f"bias_{i}"] = np.asarray(bias, np.float32)
    return _one_frame(out)


def _one_frame(p: dict) -> dict:
    """A frame-stack policy whose mask shows only the newest frame (trained beside runs
    with memory, TrainConfig.history) as a one-observation policy: the hidden frames read 0,
    so their normalised inputs are constants, folded into the first layer's bias. The files
    then take [N, SIZE], as every memoryless policy's."""
    mask = p["obs_mask"]
    if mask.ndim == 1 or mask[1:].any():
        return p
    n = len(p["obs_indices"])
    hidden = (0.0 - p["obs_mean"][n:]) / p["obs_std"][n:]
    kernel = p["kernel_0"]
    return dict(p, obs_mask=mask[0], obs_mean=p["obs_mean"][:n], obs_std=p["obs_std"][:n],
                kernel_0=kernel[:n], bias_0=(p["bias_0"] + hidden @ kernel[n:]).astype(np.float32))


def jax_policy(controller, params):
    """The policy as the evaluation runs it: jitted, vmapped over [N, SIZE] -> [N] (an
    episode's first step: a frame stack holds that observation in every frame), or over
    stacks [N, K, SIZE] for a policy with memory (the controller's frames set so that its
    own push of the newest frame makes the stack)."""
    first = jax.jit(jax.vmap(lambda o: controller.act(params, controller.init(params, o), o)[0]))

    def act(stack):
        filt = controller.init(params, stack[0])[0]
        before = jnp.concatenate([stack[1:], stack[-1:]])  # push(before, stack[0]) == stack
        return controller.act(params, (filt, before), stack[0])[0]
    stacked = jax.jit(jax.vmap(act))
    return lambda obs: (stacked if np.ndim(obs) == 3 else first)(obs)


# ---- ONNX ---------------------------------------------------------------------------------
def onnx_model(p: dict, meta: dict | None = None):
    """An onnx.ModelProto: input "obs" float32 [N, SIZE] (with memory [N, K, SIZE]), output
    "action" float32 [N, 1]."""
    # onnx only for the export command: not imported at every start of the CLI
    from onnx import TensorProto, checker, helper, numpy_helper
    tensor = lambda k, v=None: numpy_helper.from_array(np.asarray(p[k] if v is None else v), name=k)
    inits = [tensor(k) for k in ("obs_mask", "obs_indices", "obs_mean", "obs_std", "a_max")]
    node = helper.make_node
    frames = np.ndim(p["obs_mask"]) == 2
    nodes = [node("Mul", ["obs", "obs_mask"], ["masked"]),
             node("Gather", ["masked", "obs_indices"], ["picked" if frames else "selected"],
                  axis=2 if frames else 1)]
    if frames:  # frames concatenated, newest first (observation.actor_input)
        nodes.append(node("Flatten", ["picked"], ["selected"], axis=1))
    nodes += [node("Sub", ["selected", "obs_mean"], ["centred"]),
              node("Div", ["centred", "obs_std"], ["h0"])]
    n, h = int(p["num_layers"]), "h0"
    for i in range(n):
        w, b, z = f"kernel_{i}", f"bias_{i}", f"z{i}"
        inits += [tensor(w), tensor(b)]
        nodes.append(node("Gemm", [h, w, b], [z]))
        if i < n - 1:  # swish
            nodes += [node("Sigmoid", [z], [f"s{i}"]), node("Mul", [z, f"s{i}"], [f"h{i + 1}"])]
            h = f"h{i + 1}"
    if str(p["squash"]) == "clip":
        edge = np.float32(p["edge"])
        inits += [tensor("lo", -edge), tensor("hi", edge)]
        nodes.append(node("Clip", [f"z{n - 1}", "lo", "hi"], ["squashed"]))
    else:
        nodes.append(node("Tanh", [f"z{n - 1}"], ["squashed"]))
    nodes.append(node("Mul", ["squashed", "a_max"], ["action"]))
    action_size = int(np.shape(p[f"bias_{n - 1}"])[0])
    obs_shape = ["N"] + list(np.shape(p["obs_mask"]))
    graph = helper.make_graph(
        nodes, "ballbeam_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, obs_shape)],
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
    """An ONNX Runtime (CPU) session as a function [N, SIZE] (or [N, K, SIZE]) -> [N, 1]."""
    import onnxruntime as ort  # only the export command needs it: not at every CLI start
    session = ort.InferenceSession(model_bytes, providers=["CPUExecutionProvider"])
    return lambda obs: session.run(["action"], {"obs": np.asarray(obs, np.float32)})[0]


# ---- the command --------------------------------------------------------------------------
def check_observations(p: dict, n: int = 512, seed: int = 0) -> np.ndarray:
    """[n, SIZE] (with memory [n, K, SIZE]) float32 observations spread 3 training stds
    around the normaliser's mean (on the actor inputs; unused inputs random too, the mask
    must ignore them). A head on raw inputs (mean 0, std 1) gets the 0.1 of unused ones."""
    rng = np.random.default_rng(seed)
    frames = np.shape(p["obs_mask"])[:-1]  # () or (K,)
    idx = p["obs_indices"]
    mean = np.zeros(frames + (observation.SIZE,), np.float32)
    std = np.full(frames + (observation.SIZE,), 0.1, np.float32)
    if str(p["head"]) != "pid":
        mean[..., idx] = np.reshape(p["obs_mean"], frames + (len(idx),))
        std[..., idx] = np.reshape(p["obs_std"], frames + (len(idx),))
    return (mean + 3.0 * std * rng.standard_normal((n,) + mean.shape)).astype(np.float32)


def _checked(p: dict, info: dict, controller, one) -> tuple[bytes, dict, int]:
    """The ONNX bytes, and the max |action - JAX action| of numpy and ONNX Runtime on
    check_observations (more than CHECK_TOL is a bug of this module: an error)."""
    model = onnx_model(p, info).SerializeToString()
    obs = check_observations(p)
    ref = np.asarray(jax_policy(controller, one)(obs))
    diff = {"numpy": float(np.abs(numpy_policy(p, obs)[:, 0] - ref).max()),
            "onnxruntime": float(np.abs(onnx_policy(model)(obs)[:, 0] - ref).max())}
    if max(diff.values()) > CHECK_TOL:
        raise RuntimeError(f"exported policy differs from the JAX policy: {diff}")
    return model, diff, len(obs)


def export(policy_path: Path, seed_index: int = 0, out_dir: Path = DEFAULT_OUT_DIR) -> dict:
    """Write <stem>_seed<S>.onnx, .npz and .json into out_dir; check all three against JAX."""
    t0 = time.time()
    policy_path = Path(policy_path)
    env, controller, params, seeds, meta = load_policy(policy_path, filtered=False)
    if not 0 <= seed_index < len(seeds):
        raise ConfigError(f"--seed-index must be in [0, {len(seeds)}) for {policy_path.name} "
                          f"(seeds {seeds}), got {seed_index}")
    one = jax.tree_util.tree_map(lambda x: x[seed_index], params)
    p = policy_arrays(env, one)
    seed = seeds[seed_index]
    info = {"source": policy_path.name, "seed": seed, "obs": env.cfg.task.obs,
            "a_max": float(env.cfg.task.a_max), "head": str(p["head"])}
    obs_filter = meta["train"].get("obs_filter")
    if obs_filter is not None:  # (Tf, Te) of the PID filter, and the step it runs at
        p["obs_filter"] = np.asarray([*obs_filter, env.cfg.task.dt], np.float32)
        info["obs_filter"] = f"Tf={obs_filter[0]:g} Te={obs_filter[1]:g} dt={env.cfg.task.dt:g}"
    model, diff, checked = _checked(p, info, controller, one)
    stem = f"{policy_path.stem}_seed{seed}"  # not with_suffix: "vmax0.5" has a dot
    buf = io.BytesIO()
    np.savez(buf, **p)
    files = {k: Path(out_dir) / f"{stem}.{k}" for k in ("onnx", "npz", "json")}
    shape = ", ".join(["N"] + [str(d) for d in np.shape(p["obs_mask"])])
    summary = {**info, "seed_index": seed_index, "inputs": list(observation.NAMES),
               "onnx": {"input": f"obs [{shape}] float32"
                                 + (" (frames newest first)" if p["obs_mask"].ndim == 2 else "")
                                 + (" (e, e', e'' from the PID filter: sensing.filtered_obs)"
                                    if obs_filter is not None else ""),
                        "output": "action [N, 1] float32",
                        "opset": ONNX_OPSET, "ir_version": ONNX_IR_VERSION},
               "max_abs_diff_vs_jax": diff, "checked_observations": checked,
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
    print(f"exported {out['source']} seed {out['seed']} ({out['head']} actor, {out['obs']} obs, "
          f"a_max {out['a_max']:g}):")
    for kind in ("onnx", "npz", "json"):
        print(f"  {shown(out['paths'][kind])}")
    print(f"max |action - JAX action| on {out['checked_observations']} observations: "
          f"numpy {d['numpy']:.1e}, onnxruntime {d['onnxruntime']:.1e}")
    print(f"input {out['onnx']['input']} ({', '.join(out['inputs'])}); output action [N, 1] float32")

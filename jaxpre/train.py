"""The host side of a training run, shared by every agent.

An agent supplies a pure, jitted ``chunk_fn(state) -> (state, metrics)`` that advances
training by one chunk (a ``lax.scan`` of iterations) and, optionally, an
``eval_fn(state, chunk_index) -> dict`` and a ``finish_fn(state) -> (state, dict)`` run once
after the last chunk. ``run_training`` then does, between chunks:

* the evaluation, every ``eval_every`` chunks and at the end (never if ``eval_every <= 0``);
* a progress bar with simulation steps, the last return and steps/s;
* one CSV row per chunk, and one row per evaluation in ``evals.csv``: a dict returned by
  ``chunk_fn``, ``eval_fn`` or ``finish_fn`` may carry an ``"evals"`` list of row dicts (an
  evaluation finished in that chunk, with its own ``sim_steps``), which the driver stamps
  with the chunk and appends. Both files are rewritten atomically after every chunk, so a
  run cut at any point keeps everything it has measured;
* an atomic checkpoint of the whole state (replay included), so that a killed run
  restarted with the same ``run_dir`` goes on to the same result as a straight run;
* a JSON manifest (config, seed, versions, device, git revision, command line);
* a stop on divergence: when one of the agent's ``finite_keys`` metrics of a chunk is NaN
  or inf (or a ``*_finite`` flag is 0), the run writes that chunk's row to the CSV, keeps
  the last good checkpoint and raises :class:`jaxpre.errors.NonFiniteError` naming it.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
import typing
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from jaxpre.errors import NonFiniteError, UserError

CHECKPOINT = "checkpoint.npz"
LOG = "log.csv"
EVALS = "evals.csv"
MANIFEST = "manifest.json"


# ---------------------------------------------------------------------- checkpoints


def atomic_write(path: str | os.PathLike, write: Callable[[object], None]) -> None:
    """Write a file through ``write(f)`` to a temp file beside it, fsync, rename into place,
    and fsync the folder: a reader sees the old file or the new one, never a torn one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def save_checkpoint(path: str | os.PathLike, state, meta: dict) -> None:
    """Write every leaf of ``state`` and a JSON ``meta`` block to one .npz, atomically."""
    leaves = jax.device_get(jax.tree.leaves(state))
    arrays = {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays["meta_json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    atomic_write(Path(path), lambda f: np.savez(f, **arrays))


def load_checkpoint(path: str | os.PathLike, template):
    """Restore a state saved by ``save_checkpoint`` into the structure of ``template``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    leaves, treedef = jax.tree.flatten(template)
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta_json"]).decode())
            loaded = [z[f"leaf_{i:05d}"] for i in range(len(leaves))]
            if f"leaf_{len(leaves):05d}" in z.files:
                raise ValueError("checkpoint has more leaves than the state")
    except (OSError, KeyError, ValueError, EOFError) as e:
        raise UserError(f"checkpoint {path} does not match this run's state: {e}") from e
    for i, (a, b) in enumerate(zip(leaves, loaded, strict=True)):
        if np.shape(a) != b.shape or np.asarray(a).dtype != b.dtype:
            raise UserError(
                f"checkpoint {path}: leaf {i} is {b.dtype}{list(b.shape)}, "
                f"the state wants {np.asarray(a).dtype}{list(np.shape(a))}"
            )
    return jax.tree.unflatten(treedef, [jax.numpy.asarray(x) for x in loaded]), meta


# ------------------------------------------------------------------------- manifest


def git_revision() -> str:
    """The repository's HEAD, with ``-dirty`` if tracked files changed; ``unknown`` outside.

    ``JAXPRE_GIT_REVISION`` overrides it: a tree copied to another machine (the GPU machine
    gets the working tree over a stale ``.git``) is told its revision by the caller."""
    override = os.environ.get("JAXPRE_GIT_REVISION", "").strip()
    if override:
        return override
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if len(rev) != 40 or any(c not in "0123456789abcdef" for c in rev):
        return "unknown"  # not a git checkout (e.g. a copied tree)
    return rev + ("-dirty" if dirty else "")


def package_versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in (
        "jaxpre",
        "jax",
        "jaxlib",
        "flax",
        "optax",
        "brax",
        "mujoco",
        "mujoco-mjx",
        "gymnasium",
        "ale-py",
        "numpy",
    ):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def device_info() -> dict:
    devs = jax.devices()
    return {"platform": devs[0].platform, "kind": devs[0].device_kind, "count": len(devs)}


def to_jsonable(x):
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: to_jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_jsonable(v) for v in x]
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        a = np.asarray(x)
        return a.item() if a.ndim == 0 else a.tolist()
    if isinstance(x, str | int | float | bool) or x is None:
        return x
    return str(x)


def make_manifest(**fields) -> dict:
    return {
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": sys.argv,
        "git_revision": git_revision(),
        "versions": package_versions(),
        "device": device_info(),
        **{k: to_jsonable(v) for k, v in fields.items()},
    }


# what must match for a run_dir's checkpoint to be resumed; the run length may grow
_RUN_KEYS = ("algo", "seed", "config", "hyper", "demos")
_LENGTH_KEYS = ("total_sim_steps", "total_frames")
# config fields that change only the speed, never the results: they may differ on resume
# (ACER's emulator threads: the same frames and rewards at 1 and 2 threads, tests/test_atari_env)
_SPEED_KEYS = ("env_threads",)


def _check_same_run(
    path: Path, manifest: dict | None, keys=_RUN_KEYS, length_may_grow: bool = True
) -> None:
    """Refuses to resume a checkpoint written by a run with other settings: ``keys`` of the
    manifest must match, those of the config except its run length if ``length_may_grow``."""
    if manifest is None or not path.exists():
        return
    old = json.loads(path.read_text())
    new = json.loads(json.dumps(manifest, sort_keys=True))  # the form it is stored in

    def key(m, k):
        v = m.get(k)
        if k == "config" and isinstance(v, dict):
            skip = _SPEED_KEYS + (_LENGTH_KEYS if length_may_grow else ())
            v = {f: x for f, x in v.items() if f not in skip}
        return v

    diff = [k for k in keys if k in new and key(old, k) != key(new, k)]
    if diff:
        detail = ""
        if "config" in diff and all(isinstance(m.get("config"), dict) for m in (old, new)):
            o, n = key(old, "config"), key(new, "config")
            fields = sorted(f for f in set(o) | set(n) if o.get(f, "(none)") != n.get(f, "(none)"))
            detail = (
                " (config: "
                + ", ".join(
                    f"{f} {o.get(f, '(none)')!r} there, {n.get(f, '(none)')!r} now" for f in fields
                )
                + ")"
            )
            if "physics" in fields and "physics" in o:
                detail += f"; to resume it, pass --physics {o['physics']}"
            elif "physics" in fields:
                detail += "; it ran before runs recorded their physics (on 'brax')"
        raise UserError(
            f"{path.parent} holds a checkpoint of a run with different {', '.join(diff)}"
            f"{detail}; resume it with the same settings, or start afresh (--no-resume or "
            "another run folder)"
        )


def write_json(path: str | os.PathLike, obj: dict) -> None:
    data = json.dumps(obj, indent=2, sort_keys=True).encode()
    atomic_write(Path(path), lambda f: f.write(data))


# ---------------------------------------------------------------------------- CSV log


def _read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _write_rows(path: Path, rows: list[dict], empty_ok: bool = False) -> None:
    """Rewrite ``path`` atomically with ``rows`` (no file for no rows, unless ``empty_ok``
    and one is there: then it is removed)."""
    if not rows:
        if empty_ok and path.exists():
            path.unlink()
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))

    def write(f):
        import io

        s = io.StringIO()
        w = csv.DictWriter(s, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
        f.write(s.getvalue().encode())

    atomic_write(path, write)


# ------------------------------------------------------------------------ divergence


def nonfinite_metrics(row: dict, keys) -> list[str]:
    """The metrics of ``row`` among ``keys`` (in their order) that are NaN or inf, as
    ``"name is value"``; a ``*_finite`` key is a flag that is bad when it is not 1."""
    bad = []
    for k in keys:
        if k not in row:
            continue
        v = np.asarray(row[k], dtype=np.float64)
        if k.endswith("_finite"):
            if not np.all(v == 1.0):
                bad.append(f"{k} is 0 (a parameter is nan or inf)")
        elif not np.all(np.isfinite(v)):
            first = v.reshape(-1)[~np.isfinite(v.reshape(-1))][0]
            bad.append(f"{k} is {first}")
    return bad


def _stop_nonfinite(rd: Path | None, rows: list[dict], row: dict, bad: list[str], kept):
    """Writes the diverged chunk's row to the log (not the state to the checkpoint), raises.
    ``kept``: the chunks done in the run's checkpoint (None: this run has none yet)."""
    rows.append(row)
    where = ""
    if rd is not None:
        _write_rows(rd / LOG, rows)
        ckpt = rd / CHECKPOINT
        has = f"{ckpt} keeps the state after {kept} chunks" if kept else "no checkpoint yet"
        where = f"; its row is in {rd / LOG}, {has}"
    also = f" (also {', '.join(b.split(' is ')[0] for b in bad[1:])})" if len(bad) > 1 else ""
    err = NonFiniteError(f"chunk {row['chunk']}: {bad[0]}{also}; the run stopped{where}")
    err.row, err.bad = row, bad
    raise err


_TEMP = re.compile(r"^\..+\.[A-Za-z0-9_]+\.tmp$")  # atomic_write's: .<name>.<random>.tmp


def remove_stale_temps(folder: Path) -> None:
    """Removes the temp files of any ``atomic_write`` into ``folder`` killed mid-write
    (SIGKILL, power cut): the checkpoint's, the logs', the evaluations', the manifest's."""
    for tmp in Path(folder).glob(".*.tmp"):
        if _TEMP.match(tmp.name) and tmp.is_file():
            tmp.unlink(missing_ok=True)


# ------------------------------------------------------------------------ the driver


def _scalars(metrics: dict) -> dict:
    out = {}
    for k, v in jax.device_get(metrics).items():
        a = np.asarray(v)
        out[k] = a.item() if a.size == 1 else a.tolist()
    return out


def run_training(
    *,
    state,
    chunk_fn: Callable,
    num_chunks: int,
    eval_fn: Callable | None = None,
    eval_every: int = 1,
    run_dir: str | os.PathLike | None = None,
    manifest: dict | None = None,
    resume: bool = True,
    checkpoint_every: int = 1,
    progress: bool = True,
    desc: str = "train",
    steps_key: str = "sim_steps",
    return_key: str = "eval_return",
    progress_fn: Callable[[int, dict], None] | None = None,
    max_wall_s: float | None = None,
    finite_keys: typing.Sequence[str] = (),
    finish_fn: Callable | None = None,
    evals: list | None = None,
):
    """Run ``num_chunks`` chunks of ``chunk_fn`` from ``state``; returns ``(state, rows)``.

    ``rows`` holds one dict of host scalars per chunk, the same rows as ``log.csv``. With a
    ``run_dir`` that holds a checkpoint and ``resume=True``, the run continues from it; the
    CSVs are cut back to the checkpoint's chunk first, so no row is written twice.

    ``finish_fn(state) -> (state, dict)`` runs once when the loop ends (last chunk or
    ``max_wall_s``), after the last checkpoint: its state is returned, not saved, and its
    evaluation rows carry ``chunk`` = the number of chunks done (so a resumed run drops
    them and computes them again). ``evals``: a list to fill with the rows of ``evals.csv``.

    ``checkpoint_every``: save the state to ``run_dir`` every that many chunks and after the
    last one; 0 never saves it (a cut run then starts again from the beginning).

    ``max_wall_s``: stop after the first chunk that ends this many seconds after the start,
    treating it as the last one (evaluation and checkpoint); a later call with the same
    ``run_dir`` resumes from there.

    ``finite_keys``: chunk metrics that must be finite (a ``*_finite`` one must be 1). The
    first chunk where one is not ends the run before its evaluation: its row goes to the
    CSV, the checkpoint keeps the last good state, and ``NonFiniteError`` names the first
    bad metric in ``finite_keys`` order.
    """
    if num_chunks < 1:
        raise ValueError(f"num_chunks must be >= 1, got {num_chunks}")
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every must be >= 0 (0: never), got {checkpoint_every}")
    rows: list[dict] = []
    ev_rows: list[dict] = [] if evals is None else evals
    del ev_rows[:]
    start = 0
    kept = None  # chunks done in this run's checkpoint
    rd = Path(run_dir) if run_dir is not None else None
    if rd is not None:
        rd.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(rd)
        ckpt = rd / CHECKPOINT
        if resume and ckpt.exists():
            _check_same_run(rd / MANIFEST, manifest)
            state, meta = load_checkpoint(ckpt, state)
            start = kept = int(meta["chunks_done"])
            rows = [r for r in _read_rows(rd / LOG) if int(float(r["chunk"])) < start]
            # a key a chunk did not log reads back as "": drop it, as the chunk had it
            rows = [{k: _parse(v) for k, v in r.items() if v != ""} for r in rows]
            _write_rows(rd / LOG, rows)
            old = [r for r in _read_rows(rd / EVALS) if int(float(r["chunk"])) < start]
            ev_rows.extend({k: _parse(v) for k, v in r.items() if v != ""} for r in old)
            _write_rows(rd / EVALS, ev_rows, empty_ok=True)
        elif (rd / EVALS).exists():
            (rd / EVALS).unlink()  # a fresh run: no evaluations of an earlier one
        if manifest is not None:
            m = dict(manifest, resumed_from_chunk=start, num_chunks=num_chunks)
            write_json(rd / MANIFEST, m)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=num_chunks, initial=start, desc=desc, unit="chunk", dynamic_ncols=True)
    t_last = t_start = time.perf_counter()
    steps_last = None

    def take_evals(out: dict, c: int) -> dict:
        out = dict(out)
        ev_rows.extend({"chunk": c, **r} for r in out.pop("evals", None) or ())
        return out

    c = start - 1
    try:
        for c in range(start, num_chunks):
            state, metrics = chunk_fn(state)
            row = {"chunk": c, **_scalars(take_evals(metrics, c))}
            bad = nonfinite_metrics(row, finite_keys)
            if bad:
                _stop_nonfinite(rd, rows, row, bad, kept)
            out_of_time = max_wall_s is not None and time.perf_counter() - t_start >= max_wall_s
            last = c == num_chunks - 1 or out_of_time
            if eval_fn is not None and eval_every > 0 and ((c + 1) % eval_every == 0 or last):
                row.update(_scalars(take_evals(eval_fn(state, c), c)))
            now = time.perf_counter()
            steps = row.get(steps_key)
            if steps is not None and steps_last is not None and now > t_last:
                row["steps_per_s"] = (steps - steps_last) / (now - t_last)
            row["wall_s"] = now - t_last
            t_last, steps_last = now, steps
            rows.append(row)
            if rd is not None:
                _write_rows(rd / LOG, rows)
                _write_rows(rd / EVALS, ev_rows)
                if checkpoint_every and ((c + 1) % checkpoint_every == 0 or last):
                    save_checkpoint(rd / CHECKPOINT, state, {"chunks_done": c + 1})
                    kept = c + 1
            if progress_fn is not None:
                progress_fn(c, row)
            if bar is not None:
                post = {}
                if steps is not None:
                    post[steps_key] = f"{int(steps):,}"
                ret = next((r[return_key] for r in reversed(ev_rows) if return_key in r), None)
                if ret is None:
                    ret = next((r[return_key] for r in reversed(rows) if return_key in r), None)
                if ret is not None:
                    post["return"] = f"{ret:.1f}"
                if "steps_per_s" in row:
                    post[f"{steps_key}/s"] = f"{row['steps_per_s']:,.0f}"
                bar.set_postfix(post)
                bar.update(1)
            if out_of_time:
                if c < num_chunks - 1:
                    print(f"stopped after chunk {c + 1} of {num_chunks}: max_wall_s reached")
                break
        if finish_fn is not None:
            state, out = finish_fn(state)
            take_evals(out, c + 1)
            if rd is not None:
                _write_rows(rd / EVALS, ev_rows)
    finally:
        if bar is not None:
            bar.close()
    return state, rows


def _parse(v: str):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return int(f) if f.is_integer() and "." not in v and "e" not in v.lower() else f

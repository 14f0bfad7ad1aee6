"""What the command-line entry points share: the run directory contract and one-line errors."""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import signal
import sys
import time
from typing import Any, Callable, Optional

from gwil_jax import checkpoint


class UsageError(Exception):
    """Bad input from the user; reported as one line, exit status 2."""


# The config fields a resume may change: how long the run goes on, when it evaluates and
# checkpoints, and where an expert's demo goes (none changes the compiled step or the training's course).
RESUMABLE_CHANGES = ("num_iterations", "minutes", "eval_every", "checkpoint_every", "checkpoint_replay", "demo_out",
                     "no_demo")
LOG_FILE = "metrics.jsonl"  # a run's log, one JSON row per logged iteration


def stored_config(run_dir: Optional[str]) -> dict:
    """The config.json of the run `--resume` continues; UsageError where `--run-dir` is not given,
    holds no run, or its config.json is damaged."""
    run_dir_of(run_dir, "", resume=True)
    config_path = os.path.join(run_dir, "config.json")
    if not os.path.isfile(config_path):
        raise UsageError(f"--resume: no run to resume in {run_dir}")
    try:
        return read_config(config_path)
    except UsageError as e:
        raise UsageError(f"--resume: {e}") from None


def config_of(cls, fields: dict, source: str = "config.json"):
    """The frozen dataclass `cls` from its config.json form (`json_fields`': lists for tuples, a
    dict for a nested config); a field `fields` lacks keeps its default, keys that are not fields
    are ignored. UsageError, naming `source`, where a value does not make a valid config."""
    kw = {}
    for field in dataclasses.fields(cls):
        if field.name not in fields:
            continue
        value, default = fields[field.name], field.default
        if dataclasses.is_dataclass(default) and isinstance(value, dict):
            value = config_of(type(default), value, source)
        kw[field.name] = _tuples(value)
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise UsageError(f"{source} is damaged ({e})") from None


def resumed_fields(cls, args: argparse.Namespace) -> dict:
    """The fields of the resumed run's config (`args.stored`, read from `args.run_dir`) as a `cls`
    holds them, checked to make one (`config_of`)."""
    config = config_of(cls, args.stored, f"--resume: {os.path.join(args.run_dir, 'config.json')}")
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}


def _tuples(value):
    """JSON's lists, at any depth, as the tuples a frozen config holds."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def with_run_fields(args: argparse.Namespace, fields: dict) -> argparse.Namespace:
    """Parsed `args` with `stored`, the config.json of the run `--resume` continues (None for a new
    run), and each of the run's own fields beside its config (`fields`: name -> a new run's value,
    or a function giving it) that it was not given: the resumed run's, else the new run's."""
    args.stored = stored_config(args.run_dir) if args.resume else None
    stored = args.stored or {}
    for name, default in fields.items():
        if getattr(args, name) is None:
            setattr(args, name, stored[name] if name in stored else default() if callable(default) else default)
    return args


def device_preset() -> str:
    """A new run's preset: gpu where jax has a GPU, else cpu."""
    import jax

    return "gpu" if jax.default_backend() == "gpu" else "cpu"


def resume_defaults(config, config_json: str, fields) -> dict:
    """`check_run_dir`'s `defaults`: a config field that an older config.json lacks counts as the
    config class's default (`config`, an instance of it), and a run field (`fields`) as this call's."""
    given = json.loads(config_json)
    return {**json_fields(config), **{k: given[k] for k in fields}}


def run_dir_of(given: Optional[str], name: str, resume: bool) -> str:
    """`--run-dir`, or for a new run `runs/<name>-<timestamp>`; `--resume` needs it given (a new
    timestamped directory holds nothing to continue)."""
    if given:
        return given
    if resume:
        raise UsageError("--resume continues the run in --run-dir DIR: pass it")
    return os.path.join("runs", f"{name}-{time.strftime('%Y%m%d-%H%M%S')}")


def check_run_dir(run_dir: str, config_json: str, stored: Optional[dict], defaults: Optional[dict] = None) -> None:
    """A new run (`stored` None) needs a new directory that can be created; `--resume` needs the
    run's config.json (`stored`, as `stored_config` read it) to be the same config, up to
    `RESUMABLE_CHANGES`, and a log (`LOG_FILE`) whose lines are rows, but for a last one cut off by
    a kill. A field that the stored config lacks (written before the field existed) counts as its
    value in `defaults`."""
    if stored is not None:
        old, new = _flat(_with_defaults(stored, defaults or {})), _flat(json.loads(config_json))
        changed = [k for k in sorted(set(old) | set(new)) if k not in RESUMABLE_CHANGES and old.get(k) != new.get(k)]
        if changed:
            shown = ", ".join(f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in changed)
            raise UsageError(f"--resume: {run_dir} was started with another config ({shown}); leave those flags "
                             "out, or pass the run's values")
        try:  # a damaged log is refused before anything is written
            read_log(os.path.join(run_dir, LOG_FILE))
        except UsageError as e:
            raise UsageError(f"--resume: {e}") from None
    elif os.path.exists(run_dir):
        raise UsageError(f"run directory {run_dir} exists; pass --resume to continue it or choose another")
    else:
        check_creatable(run_dir, "the run directory")


def _flat(config: dict, prefix: str = "") -> dict:
    """A config.json's fields with a nested config's as `sac.batch_size` and so on."""
    out = {}
    for k, v in config.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def check_creatable(path: str, what: str) -> None:
    """UsageError unless `path`, a file or directory that is not there yet or a file to replace,
    could be written (its missing parent directories made too): checked at the start, not after
    the compile or the training, and nothing is made."""
    if os.path.isdir(path):
        raise UsageError(f"cannot write {what} {path}: it is a directory")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise UsageError(f"cannot write {what} {path}: it is read-only")
    ancestor = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(ancestor):
        ancestor = os.path.dirname(ancestor)
    if not (os.path.isdir(ancestor) and os.access(ancestor, os.W_OK)):
        raise UsageError(f"cannot write {what} {path}: {ancestor} is not a writable directory")


def json_fields(config) -> dict:
    """A config dataclass's fields as its config.json holds them (tuples as lists, the rest
    JSON-native or str): what `check_run_dir` compares, and its `defaults`."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=str))


def run_config_json(config, args: argparse.Namespace, fields, **overrides) -> str:
    """A run directory's config.json: the config dataclass's fields and the run's own (`fields`,
    their values read from `args`), with `overrides` over them."""
    record = {**dataclasses.asdict(config), **{k: getattr(args, k) for k in fields}, **overrides}
    return json.dumps(record, sort_keys=True, default=str)


def read_config(config_path: str) -> dict:
    """A run's config.json; `UsageError` where it is not JSON or not a JSON object."""
    try:
        with open(config_path) as f:
            config = json.load(f)
    except ValueError as e:  # json's JSONDecodeError and a file that is not UTF-8 both are
        raise UsageError(f"{config_path} is damaged ({type(e).__name__}: {e})") from None
    if not isinstance(config, dict):
        raise UsageError(f"{config_path} is damaged (a JSON {type(config).__name__}, not an object)")
    return config


def _with_defaults(stored: dict, defaults: dict) -> dict:
    """`stored` with the fields it lacks, at any depth (`sac`'s too), taken from `defaults`."""
    out = dict(defaults)
    for k, v in stored.items():
        out[k] = _with_defaults(v, out[k]) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def add_sac_flags(p: argparse.ArgumentParser) -> None:
    """The flags that set `sac.SACConfig` fields over a preset's (`sac_overrides` reads them)."""
    p.add_argument("--hidden", help="SAC's hidden layer widths, comma-separated, for actor and critics alike "
                                    "(default: the preset's, 256,256)")
    p.add_argument("--lr", type=float, help="Adam learning rate of actor, critics and temperature alike")
    p.add_argument("--init-alpha", type=float, help="SAC's initial temperature (default 1.0)")
    p.add_argument("--discount", type=float, help="SAC's discount (default 0.99)")
    p.add_argument("--target-entropy", type=float, metavar="H", dest="target_entropy_per_dim",
                   help="SAC's target entropy per action dimension, in nats (default -1; higher explores more)")
    p.add_argument("--batch-size", type=int, help="SAC's minibatch size (default: the preset's)")


def index_tuple(text: str) -> tuple:
    """argparse type: "2,3" -> (2, 3)."""
    try:
        return tuple(int(i) for i in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated indices such as 2,3, got {text!r}") from None


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (an iteration count or period)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (a budget in minutes)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def positive_ints(text: str) -> list:
    """argparse type: comma-separated integers >= 1, e.g. 64,256 (a benchmark's axis)."""
    return [positive_int(v) for v in text.split(",")]


def output_file(text: str) -> str:
    """argparse type: a file to write results to, checked by `check_creatable` when the flags are
    read rather than after the work."""
    try:
        check_creatable(text, "the output")
    except UsageError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def sac_overrides(args) -> dict:
    """The `sac.SACConfig` fields that `add_sac_flags`' flags set; ValueError for a bad --hidden or --lr."""
    out = {}
    if args.hidden is not None:
        try:
            out["hidden"] = tuple(int(w) for w in args.hidden.split(","))
        except ValueError:
            raise ValueError(f"--hidden takes comma-separated layer widths such as 256,256, not {args.hidden!r}")
    if args.lr is not None:
        if not args.lr > 0:  # before SACConfig, whose message would name actor_lr
            raise ValueError(f"--lr must be positive, got {args.lr}")
        out.update(actor_lr=args.lr, critic_lr=args.lr, alpha_lr=args.lr)
    for flag in ("init_alpha", "discount", "batch_size", "target_entropy_per_dim"):
        if getattr(args, flag) is not None:
            out[flag] = getattr(args, flag)
    return out


def read_log(log_path: str) -> tuple:
    """(rows, lines) of a run's JSONL log, one row per logged iteration (each with "iteration"),
    without a last line cut off mid-write by a kill; a missing log: ([], []). Any other line
    that is not a row: `UsageError`."""
    if not os.path.exists(log_path):
        return [], []
    with open(log_path) as f:
        lines = f.read().splitlines(keepends=True)
    rows = []
    for n, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            row = None
        if not (isinstance(row, dict) and isinstance(row.get("iteration"), int)):
            if n == len(lines):
                break
            raise UsageError(f"line {n} of {log_path} is not a log row")
        rows.append(row)
    return rows, lines


def resume_log(run_dir: str, upto_iteration: int) -> list:
    """The rows of a run's log (`LOG_FILE`) up to `upto_iteration`, the restored checkpoint's,
    and the file cut to hold just them. A run killed between checkpoints has logged iterations
    that the resumed run trains and logs again, and may have left its last line cut off; without
    the cut the log would hold those iterations twice."""
    log_path = os.path.join(run_dir, LOG_FILE)
    rows, lines = read_log(log_path)
    # The rows up to the first one past the checkpoint, not every row at or before it: a log that
    # holds iterations twice (written before this cut existed) keeps lines and rows in step.
    rows = list(itertools.takewhile(lambda row: row["iteration"] <= upto_iteration, rows))
    kept = [line if line.endswith("\n") else line + "\n" for line in lines[:len(rows)]]
    if kept != lines:
        tmp = log_path + ".tmp"
        with open(tmp, "w") as f:
            f.writelines(kept)
        os.replace(tmp, log_path)
    return rows


def resumed_state(mgr, like: Any, run_dir: str, required: Optional[Any] = None) -> Any:
    """`--resume`'s training state: the run's latest readable checkpoint (`checkpoint.restore_latest`,
    leaves marked False in `required` may be missing and come from `like`), or `like` where it has
    none yet (killed before its first; said on stderr, and its log rows go with it); UsageError
    where none can be read."""
    try:
        restored = checkpoint.restore_latest(mgr, like, required)
    except checkpoint.CheckpointError as e:
        raise UsageError(f"--resume: {e}") from None
    if restored is None:
        print(f"--resume: {run_dir} holds no checkpoint yet, so training starts over", file=sys.stderr)
        return like
    return restored


def out_of_time(elapsed_s: float, next_pass_s: float, minutes: Optional[float]) -> bool:
    """Whether a run `elapsed_s` seconds in should stop rather than start a pass (an iteration and
    its evaluation) expected to take `next_pass_s`: `--minutes` bounds the whole run, so the run ends
    on the last pass that fits, not on the first one past the budget. No budget: never."""
    return minutes is not None and elapsed_s + next_pass_s > 60.0 * minutes


class StopRequest:
    """Within `with StopRequest() as stop:` the first Ctrl-C (SIGINT) only sets `stop.requested`,
    so that a training loop can end after the iteration in flight, with a checkpoint, as a
    `--minutes` budget ends it; a second Ctrl-C interrupts at once, as usual. Off the main thread,
    where Python cannot catch signals, Ctrl-C is left as it is."""

    def __enter__(self) -> "StopRequest":
        self.requested, self._installed = False, False
        try:
            previous = signal.signal(signal.SIGINT, self._handle)
        except ValueError:  # not the main thread
            return self
        # None: a handler set outside Python, which cannot be put back; Python's own instead.
        self._previous, self._installed = previous if previous is not None else signal.default_int_handler, True
        return self

    def _handle(self, signum, frame) -> None:
        self.requested = True
        signal.signal(signal.SIGINT, self._previous)
        print("\nCtrl-C: stopping after this iteration, with a checkpoint (--resume continues); "
              "Ctrl-C again stops at once", file=sys.stderr)

    def __exit__(self, *exc) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)


def report(bar, done: int, seconds: float, line: bool = True, **metrics: str) -> None:
    """Live metrics after a tqdm bar made with `disable=None`. Where stderr is no terminal (a log
    file, a batch job) tqdm draws nothing, so a call with `line` prints them there as one line
    instead: `iteration <done>/<total> (<seconds> s): name=value …`."""
    bar.set_postfix(**metrics)
    if line and bar.disable:
        text = " ".join(f"{k}={v}" for k, v in metrics.items())
        print(f"iteration {done}/{bar.total} ({seconds:.0f} s): {text}", file=sys.stderr, flush=True)


def write_config(run_dir: str, config_json: str) -> None:
    """Create `run_dir` if need be and write its config.json; UsageError where it cannot be written."""
    try:
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            f.write(config_json)
    except OSError as e:
        raise UsageError(f"cannot write the run directory {run_dir}: {e.strerror or e}") from None


def use_compile_cache() -> Optional[str]:
    """Keep compiled programs on disk across runs (jax's persistent compilation cache), in
    `$XDG_CACHE_HOME/gwil_jax/jax` (default `~/.cache/...`) unless `JAX_COMPILATION_CACHE_DIR` is
    set (empty: no cache). A second run of the same config then skips most of its compile (the
    README's command on 2 CPU cores: the first iteration 59 s -> 35 s). Only takes effect before the
    process's first compile. Returns the directory, or None."""
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return os.environ["JAX_COMPILATION_CACHE_DIR"] or None
    import jax

    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.join(root, "gwil_jax", "jax")
    jax.config.update("jax_compilation_cache_dir", path)
    return path


def main(run: Callable, errors: tuple = ()) -> Callable:
    """Wrap `run(argv)` so that `UsageError` (and `errors`) print one line and exit 2; compiled
    programs are cached on disk (`use_compile_cache`)."""

    def wrapped(argv=None):
        use_compile_cache()
        try:
            return run(argv)
        except (UsageError, *errors) as e:
            print(f"error: {e}", file=sys.stderr)
            sys.exit(2)

    return wrapped

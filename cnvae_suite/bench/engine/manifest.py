"""Trial specs and frozen manifests: every method runs the identical, seeded list of starting states.

A manifest is made once from a seed (trial i of a group is the same trial whatever the group's
count), saved as JSON with its meta (seed, env, max_steps), and read back by every later run.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_json_atomic


TASKS = ("positioning", "grasping", "grasping_2f85")  # the grasping tasks: engine.trial.GRASP_TASK_GRIPPERS
OBJECT_SETS = ("known", "unseen")
MANIFEST_FORMAT = "cnvae-suite trial manifest"
MANIFEST_VERSION = 1

# (task, object_set, object_name, condition, n_trials)
TrialGroup = tuple[str, str, str, str, int]
OffsetSampler = Callable[[np.random.Generator], "tuple[float, float]"]


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """Everything that determines one trial.

    trial_id: unique, stable name, "<task>/<object_set>/<object_name>/<index>".
    task: "positioning", "grasping" (with the env's gripper) or "grasping_2f85" (with the Robotiq
        2F-85, the camera kept where it was).  object_set: "known" or "unseen".
    condition: the object name given to the model as condition (the object itself when known,
        its `similar_to` object when unseen).
    start_offset_xy_m: where the object starts relative to the target pre-grasp place, metres.
    seed: seed for anything random inside the trial.
    """

    trial_id: str
    task: str
    object_name: str
    object_set: str
    condition: str
    start_offset_xy_m: tuple[float, float]
    seed: int

    def __post_init__(self) -> None:
        for name in ("trial_id", "object_name", "condition"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise CnvaeError(f"trial {self.trial_id!r}: {name} is {value!r}; expected a non-empty name")
        _check_choice(f"trial {self.trial_id!r}: task", self.task, TASKS)
        _check_choice(f"trial {self.trial_id!r}: object_set", self.object_set, OBJECT_SETS)
        if self.object_set == "known" and self.condition != self.object_name:
            raise CnvaeError(
                f"trial {self.trial_id!r}: a known object is conditioned on itself, "
                f"but condition is {self.condition!r} for object {self.object_name!r}"
            )
        object.__setattr__(self, "start_offset_xy_m", _as_offset_xy_m(self.start_offset_xy_m, self.trial_id))
        if not is_whole_number(self.seed) or self.seed < 0:
            raise CnvaeError(f"trial {self.trial_id!r}: seed is {self.seed!r}; expected a whole number >= 0")
        object.__setattr__(self, "seed", int(self.seed))

    def to_dict(self) -> dict[str, Any]:
        """The spec as a JSON-ready dict (the offset as a 2-element list)."""
        data = dataclasses.asdict(self)
        data["start_offset_xy_m"] = list(self.start_offset_xy_m)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrialSpec":
        """Rebuild a spec from `to_dict()` output; CnvaeError on missing or unknown fields."""
        if not isinstance(data, Mapping):
            raise CnvaeError(f"a trial spec is {type(data).__name__}; expected an object with fields {SPEC_FIELDS}")
        missing = [f for f in SPEC_FIELDS if f not in data]
        unknown = [k for k in data if k not in SPEC_FIELDS]
        if missing or unknown:
            raise CnvaeError(
                f"trial spec {data.get('trial_id', '?')!r} has missing fields {missing} / unknown fields "
                f"{unknown}; expected exactly {SPEC_FIELDS}"
            )
        return cls(**{f: data[f] for f in SPEC_FIELDS})

SPEC_FIELDS = tuple(f.name for f in dataclasses.fields(TrialSpec))


def make_manifest(groups: Iterable[Sequence[Any]], seed: int, sample_start_offset: OffsetSampler) -> list[TrialSpec]:
    """All trials of a run, deterministic from `seed`.

    groups: (task, object_set, object_name, condition, n_trials) per object and task.
    sample_start_offset(rng) -> (x, y) in metres, drawn from the trial's own generator.
    Each trial's generator is seeded from (sha256 of "<task>/<object_set>/<object_name>", its index,
    seed), so a trial's offset and seed depend neither on the other groups nor on their order,
    nor on n_trials (trial 7 is the same in a 10-trial and a 50-trial profile).
    """
    seed = _check_seed(seed)
    specs: list[TrialSpec] = []
    seen_keys: set[str] = set()
    for group in groups:
        task, object_set, object_name, condition, n_trials = _check_group(group)
        key = f"{task}/{object_set}/{object_name}"
        if key in seen_keys:
            raise CnvaeError(f"trial group {key!r} is listed twice; each (task, object set, object) once")
        seen_keys.add(key)
        key_words = stable_words(key)
        width = max(3, len(str(n_trials - 1)))
        for index in range(n_trials):
            # Fixed-length prefix (8 key words, index) then the seed: no two groups share entropy.
            offset_seq, seed_seq = np.random.SeedSequence([*key_words, index, seed]).spawn(2)
            offset = sample_start_offset(np.random.default_rng(offset_seq))
            specs.append(
                TrialSpec(
                    trial_id=f"{key}/{index:0{width}d}",
                    task=task,
                    object_name=object_name,
                    object_set=object_set,
                    condition=condition,
                    start_offset_xy_m=offset,
                    seed=int(seed_seq.generate_state(1, np.uint32)[0]),
                )
            )
    return specs


def save_manifest(path: str | os.PathLike, manifest: Sequence[TrialSpec], meta: Mapping[str, Any]) -> None:
    """Write the manifest and its `meta` (seed, profile, ...) as JSON, atomically."""
    specs = check_manifest(manifest)
    write_json_atomic(
        path,
        {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "meta": dict(meta),
            "trials": [spec.to_dict() for spec in specs],
        },
    )


def load_manifest(path: str | os.PathLike) -> list[TrialSpec]:
    """The trials of a saved manifest, in order; CnvaeError naming the problem if it is corrupt."""
    return _read_manifest(path)[0]


def load_manifest_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The `meta` dict saved with a manifest."""
    return _read_manifest(path)[1]


def check_manifest_meta(path: str | os.PathLike, saved: Mapping[str, Any], wanted: Mapping[str, Any]) -> None:
    """CnvaeError naming the first key of `wanted` (seed, max_steps, env_meta, ...) whose value the saved
    manifest's meta does not share: its finished trials would not be this run's."""
    for key, value in wanted.items():
        if saved.get(key) != value:
            shown = "" if key == "env_meta" else f" {saved.get(key)!r} ({value!r} now)"
            raise CnvaeError(f"trial manifest {path} was made with another {key}{shown}, so its finished trials are "
                             f"not this run's; use another --runs-dir (stress: --results-dir), or move that folder away")


def manifest_groups(manifest: Sequence[TrialSpec]) -> list[tuple[str, str, str, str, int]]:
    """(task, object_set, object_name, condition, n_trials) per group of a manifest, in its order."""
    counts: dict[tuple[str, str, str, str], int] = {}
    for spec in manifest:
        key = (spec.task, spec.object_set, spec.object_name, spec.condition)
        counts[key] = counts.get(key, 0) + 1
    return [(*key, n) for key, n in counts.items()]


def _read_manifest(path: str | os.PathLike) -> tuple[list[TrialSpec], dict[str, Any]]:
    path = Path(path)
    advice = "delete it to generate a new one from the seed"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CnvaeError(f"no trial manifest at {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CnvaeError(f"trial manifest {path} is corrupt (not valid JSON: {exc}); {advice}") from None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        raise CnvaeError(f"{path} is not a trial manifest (no \"format\": \"{MANIFEST_FORMAT}\"); {advice}")
    if data.get("version") != MANIFEST_VERSION:
        raise CnvaeError(f"trial manifest {path} has version {data.get('version')!r}; this code reads version {MANIFEST_VERSION}")
    if not isinstance(data.get("trials"), list) or not isinstance(data.get("meta"), dict):
        raise CnvaeError(f"trial manifest {path} is corrupt (\"trials\" must be a list and \"meta\" an object); {advice}")
    try:
        specs = check_manifest([TrialSpec.from_dict(item) for item in data["trials"]])
    except CnvaeError as exc:
        raise CnvaeError(f"trial manifest {path} is corrupt: {exc}; {advice}") from None
    return specs, data["meta"]


def is_whole_number(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _check_choice(what: str, value: Any, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise CnvaeError(f"{what} is {value!r}; expected one of {', '.join(allowed)}")


def _check_seed(seed: Any) -> int:
    if not is_whole_number(seed) or seed < 0:
        raise CnvaeError(f"seed is {seed!r}; expected a whole number >= 0")
    return int(seed)


def _check_group(group: Any) -> TrialGroup:
    if isinstance(group, (str, bytes)) or not isinstance(group, Sequence) or len(group) != 5:
        raise CnvaeError(f"trial group {group!r} must be (task, object_set, object_name, condition, n_trials)")
    task, object_set, object_name, condition, n_trials = group
    _check_choice(f"trial group {tuple(group)!r}: task", task, TASKS)
    _check_choice(f"trial group {tuple(group)!r}: object_set", object_set, OBJECT_SETS)
    for what, name in (("object_name", object_name), ("condition", condition)):
        if not isinstance(name, str) or not name or "/" in name:
            raise CnvaeError(f"trial group {tuple(group)!r}: {what} is {name!r}; expected a name without '/'")
    if not is_whole_number(n_trials) or n_trials < 1:
        raise CnvaeError(f"trial group {tuple(group)!r}: n_trials is {n_trials!r}; expected a whole number >= 1")
    return task, object_set, object_name, condition, int(n_trials)


def check_manifest(manifest: Any) -> list[TrialSpec]:
    specs = list(manifest)
    seen: set[str] = set()
    for spec in specs:
        if not isinstance(spec, TrialSpec):
            raise CnvaeError(f"manifest entry {spec!r:.80} is not a TrialSpec")
        if spec.trial_id in seen:
            raise CnvaeError(f"trial id {spec.trial_id!r} appears twice in the manifest; trial ids are unique")
        seen.add(spec.trial_id)
    return specs


def _as_offset_xy_m(value: Any, trial_id: str) -> tuple[float, float]:
    try:
        x_m, y_m = value
        offset = (float(x_m), float(y_m))
        ok = all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in (x_m, y_m))
    except (TypeError, ValueError):
        ok = False
    if not ok or not all(math.isfinite(v) for v in offset):
        raise CnvaeError(f"trial {trial_id!r}: start_offset_xy_m is {value!r}; expected two finite numbers (x, y) in metres")
    return offset


def stable_words(text: str) -> list[int]:
    """Eight 32-bit words of sha256(text): the same on every machine and Python run, unlike hash()."""
    digest = hashlib.sha256(text.encode()).digest()
    return [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 32, 4)]

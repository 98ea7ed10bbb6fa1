"""Nothing in ``DIR/.runs`` can change a certificate, fail a job or hang it.

``certify CONFIG --out DIR`` keeps the proof (``<key>.proof.json``) and the
finished runs (``<key>-<controller>-<run>.npz/.json``) in ``DIR/.runs`` for
a resume. Every entry carries the key it was saved under (config hash,
controllers, code fingerprint) and SHA-256 checksums of what it stores; a
run is also checked field by field against the config. Whatever does not
pass is noted on stderr, deleted and recomputed: the certificate is
byte-identical to a clean run's. The tampering is the red team's: a proof
of another config under this key, one word or one number of the proof
edited, ``x`` halved, a truncated ``.npz``, a shortened ``x``,
``diverged_at: "abc"``, a FIFO and a link to ``/dev/zero`` in place of a
file; plus a few of the same classes (NaN, pickled arrays, events that are
not a list). An unreadable ``.runs`` is exit 2 with one line, before any
work.

The entries are made in this process (``RunCache.put`` of real runs, the
real proof through ``_prove_or_resume``), tampered, then judged by the real
CLI in a subprocess; the in-process tests go through every case one by one.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import yaml

from deepmpc_verify import cli, pipeline
from deepmpc_verify.config import load_config_source
from deepmpc_verify.montecarlo import (
    PROOF_SCHEMA,
    InProcess,
    Task,
    canonical_json,
    run_monte_carlo,
    sha256_hex,
)
from tests.conftest import EXAMPLES

#: Runs of the job: the first ten are tampered each in its own way, the last two stay clean (and are reused).
RUNS = 12
NOTE = re.compile(r"^note: (?P<path>\S+): saved run deep (?P<run>\d+) (?P<what>does not match this job|is damaged) "
                  r"\((?P<why>.+)\): recomputed$")
PROOF_NOTE = re.compile(r"^note: (?P<path>\S+): the saved proof (does not match this job|is damaged) \((?P<why>.+)\): "
                        r"proved again$")


def _tiny(name: str, path: Path) -> Path:
    data = yaml.safe_load((EXAMPLES / f"{name}.yaml").read_text())
    data["simulation"]["steps"] = 30
    data["simulation"]["controllers"] = ["deep"]
    data["monte_carlo"]["runs"] = 2
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def configs(tmp_path_factory):
    """A: wing-rock-small (exit 0). B: the paper's wing rock (exit 1). 30 steps, deep MPC only."""
    tmp = tmp_path_factory.mktemp("configs")
    return _tiny("wing-rock-small", tmp / "a.yaml"), _tiny("wing-rock", tmp / "b.yaml")


def _certify(cfg: Path, out: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(cfg), "--out", str(out),
                           "--runs", str(RUNS), "--workers", "1", *extra],
                          capture_output=True, text=True, timeout=timeout, cwd=out.parent)


def _job(cfg_path: Path):
    cfg, text = load_config_source(cfg_path)
    plan = pipeline.design(cfg, text=text)
    return cfg, plan, list(cfg.simulation.controllers)


@pytest.fixture(scope="module")
def job_b(configs):
    return _job(configs[1])


@pytest.fixture(scope="module")
def runs_b(job_b):
    """B's real runs (the trajectories a worker computes)."""
    _, plan, names = job_b
    return run_monte_carlo(plan.text, names, RUNS, InProcess())["deep"]


@pytest.fixture(scope="module")
def proved_b(job_b):
    return pipeline.prove(job_b[1])


@pytest.fixture(scope="module")
def saved_b(job_b, runs_b, proved_b, tmp_path_factory):
    """A results folder whose .runs holds B's proof and every run, as an interrupted job leaves them."""
    cfg, plan, names = job_b
    out = tmp_path_factory.mktemp("saved-b") / "out"
    cache = pipeline.run_cache(out, cfg, names)
    cache.put_proof(proved_b.proof.to_dict())  # what _prove_or_resume saves after proving
    for r, tr in enumerate(runs_b):
        cache.put(Task("deep", r), tr)
    return out, cache.key


@pytest.fixture(scope="module")
def proof_a(configs, tmp_path_factory) -> bytes:
    """The saved proof of config A (an envelope under A's key)."""
    cfg, plan, names = _job(configs[0])
    out = tmp_path_factory.mktemp("saved-a") / "out"
    cache = pipeline.run_cache(out, cfg, names)
    pipeline._prove_or_resume(plan, cache)
    return cache.proof_path.read_bytes()


@pytest.fixture(scope="module")
def clean_b(configs, tmp_path_factory):
    """B certified from scratch: the exit code and certificate.json every tampered job must reproduce."""
    out = tmp_path_factory.mktemp("clean-b") / "out"
    res = _certify(configs[1], out, "--quiet")
    assert res.returncode == 1, res.stderr
    return res.returncode, (out / "certificate.json").read_bytes()


@contextmanager
def _no_hang(seconds: int = 60):
    """Fail instead of hanging (a FIFO or /dev/zero read would block or run out of memory)."""
    def alarm(*_):
        raise AssertionError(f"a cache read did not return within {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# --------------------------------------------------------------------------- tampering, as the red team did


def _paths(runs: Path, key: str, r: int) -> tuple[Path, Path]:
    stem = runs / f"{key}-deep-{r}"
    return stem.with_suffix(".json"), stem.with_suffix(".npz")


def _npz(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _arrays(npz: Path) -> dict:
    with np.load(npz, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _rewrite(meta: Path, npz: Path, arrays: dict | None = None, edit=None) -> None:
    """Change an entry and recompute its checksums, as a careful forger would: only the field checks catch it."""
    env = json.loads(meta.read_text())
    if arrays is not None:
        data = _npz(arrays)
        npz.write_bytes(data)
        env["npz_sha256"] = sha256_hex(data)
    if edit is not None:
        edit(env["payload"])
        env["sha256"] = sha256_hex(canonical_json(env["payload"]))
    meta.write_text(json.dumps(env))


def x_halved(meta, npz):
    a = _arrays(npz)
    a["x"] = a["x"] / 2
    npz.write_bytes(_npz(a))
    return "content checksum of the arrays differs"


def npz_truncated(meta, npz):
    npz.write_bytes(npz.read_bytes()[:100])
    return "content checksum of the arrays differs"


def diverged_at_abc(meta, npz):
    _rewrite(meta, npz, edit=lambda p: p.update(diverged_at="abc"))
    return "diverged_at is 'abc', not null or a step from 1 to 30"


def x_shortened(meta, npz):
    a = _arrays(npz)
    a["x"] = a["x"][:16]
    _rewrite(meta, npz, arrays=a)
    return "its arrays have steps 15, the config 30"


def npz_fifo(meta, npz):
    npz.unlink()
    os.mkfifo(npz)
    return "not a file"


def meta_dev_zero(meta, npz):
    meta.unlink()
    meta.symlink_to("/dev/zero")
    return "not a file"


def another_config(meta, npz):
    env = json.loads(meta.read_text())
    env["config_sha256"] = "0" * 64
    meta.write_text(json.dumps(env))
    return "saved for another config: config hash differs"


def events_not_a_list(meta, npz):
    _rewrite(meta, npz, edit=lambda p: p.update(events={"status": "applied"}))
    return "events is a dict, not a list"


def u_nan(meta, npz):
    a = _arrays(npz)
    a["u"][3, 0] = np.nan
    _rewrite(meta, npz, arrays=a)
    return "u holds values that are not finite in a run that did not diverge"


def pickled_array(meta, npz):
    a = _arrays(npz)
    a["phi"] = np.array([{"x": 1}] * 30, dtype=object)
    _rewrite(meta, npz, arrays=a)
    return "damaged arrays (ValueError: Object arrays cannot be loaded when allow_pickle=False"


TAMPER = [x_halved, npz_truncated, diverged_at_abc, x_shortened, npz_fifo, meta_dev_zero, another_config,
          events_not_a_list, u_nan, pickled_array]


def test_every_tampered_entry_is_noted_deleted_and_recomputed_and_the_certificate_is_a_clean_runs(
        configs, saved_b, proof_a, clean_b, tmp_path):
    """Through the CLI: ten runs tampered ten ways and the proof of another config put under B's key."""
    code, certificate = clean_b
    src, key = saved_b
    out = tmp_path / "out"
    shutil.copytree(src, out, symlinks=True)
    runs = out / ".runs"
    reasons = {r: fn(*_paths(runs, key, r)) for r, fn in enumerate(TAMPER)}
    (runs / f"{key}.proof.json").write_bytes(proof_a)  # A's proof (exit 0) saved under B's key (exit 1)

    res = _certify(configs[1], out)
    assert res.returncode == code, res.stderr
    assert (out / "certificate.json").read_bytes() == certificate
    assert "Traceback" not in res.stderr
    assert not [ln for ln in res.stderr.splitlines() if ln.startswith(("error", "internal error", "failed"))]
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("note: ")]
    proof = [m for m in map(PROOF_NOTE.match, lines) if m]
    assert len(proof) == 1 and proof[0]["why"] == "saved for another config: config hash differs", lines
    assert proof[0]["path"] == str(runs / f"{key}.proof.json")
    noted = {int(m["run"]): m for m in map(NOTE.match, lines) if m}
    assert sorted(noted) == sorted(reasons), lines
    for r, why in reasons.items():
        assert noted[r]["why"].startswith(why), (r, noted[r]["why"], why)
        assert Path(noted[r]["path"]).name.startswith(f"{key}-deep-{r}.")
    assert len(lines) == 1 + len(reasons), lines  # one line each, nothing else
    assert f"resuming: {RUNS - len(TAMPER)} of {RUNS} runs are saved in {runs}" in res.stderr
    assert "resuming: the proof" not in res.stderr
    assert json.loads((out / "run.json").read_text())["timings"]["proof_passes"] == 1
    assert not runs.exists()  # the job completed: its saved entries, bad ones included, are gone


# --------------------------------------------------------------------------- runs, one case at a time


@pytest.fixture
def cache_b(job_b, tmp_path):
    cfg, _, names = job_b
    notes: list[str] = []
    cache = pipeline.run_cache(tmp_path / "out", cfg, names)
    cache.note = notes.append
    return cache, notes


def _same_run(a, b) -> None:
    from deepmpc_verify.montecarlo import _ARRAY_FIELDS

    for f in _ARRAY_FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    for f in ("events", "qp_fallbacks", "diverged_at", "run_s", "episodes", "episode_rms_tracking", "diagnostics_s"):
        assert getattr(a, f) == getattr(b, f), f


def test_a_clean_saved_run_is_reused_exactly_without_a_note(cache_b, runs_b):
    cache, notes = cache_b
    cache.put(Task("deep", 0), runs_b[0])
    assert cache.saved(["deep"], 1) == 1
    _same_run(cache.get(Task("deep", 0)), runs_b[0])
    assert notes == []


def _diverged_run(tr):
    """A run of B that diverged at step 20 (as the loop leaves it: NaN after the step, inf RMS of the episode)."""
    import copy

    d = copy.deepcopy(tr)
    d.diverged_at = 20
    d.x[20] = np.inf
    for name in ("x",):
        getattr(d, name)[21:] = np.nan
    for name in ("u", "u_a", "u_m", "h", "h_det", "K_norms", "mpc_inputs", "phi", "V", "predicted_next", "terminal"):
        getattr(d, name)[20:] = np.nan
    d.episode_rms_tracking = [float("inf")]
    return d


def test_a_diverged_run_round_trips_through_the_checks(cache_b, runs_b):
    cache, notes = cache_b
    d = _diverged_run(runs_b[1])
    cache.put(Task("deep", 1), d)
    _same_run(cache.get(Task("deep", 1)), d)
    assert notes == []


MORE = [
    ("controllers", lambda meta, npz: _envelope(meta, controllers=["tube", "deep"]),
     "does not match this job", "saved for controllers tube,deep, this job runs deep"),
    ("code", lambda meta, npz: _envelope(meta, code="other"), "does not match this job",
     "saved by other code: code fingerprint differs"),
    ("key", lambda meta, npz: _envelope(meta, key="f" * 64), "does not match this job", "cache key differs"),
    ("another run", lambda meta, npz: _envelope(meta, run=5), "does not match this job", "it holds run deep 5"),
    ("payload edited", lambda meta, npz: _envelope(meta, payload_qp_fallbacks=3), "does not match this job",
     "content checksum differs"),
    ("not json", lambda meta, npz: meta.write_bytes(b"\x00\xff not json"), "is damaged", "not UTF-8 text"),
    ("old format", lambda meta, npz: meta.write_text(json.dumps({"events": [], "diverged_at": None})),
     "does not match this job", "not a saved entry of this tool (no envelope)"),
    ("npz missing", lambda meta, npz: npz.unlink(), "is damaged", "its arrays are missing"),
    ("meta fifo", lambda meta, npz: (meta.unlink(), os.mkfifo(meta)), "is damaged", "not a file"),
    ("npz dev zero", lambda meta, npz: (npz.unlink(), npz.symlink_to("/dev/zero")), "is damaged", "not a file"),
    ("npz a folder", lambda meta, npz: (npz.unlink(), npz.mkdir(), (npz / "x").write_text("x")), "is damaged",
     "not a file"),
    ("float32", lambda meta, npz: _rewrite(meta, npz, arrays={**_arrays(npz), "V": _arrays(npz)["V"].astype(np.float32)}),
     "is damaged", "V holds float32 values, not float64"),
    ("an array missing", lambda meta, npz: _rewrite(meta, npz, arrays={k: v for k, v in _arrays(npz).items() if k != "phi"}),
     "is damaged", "arrays missing phi"),
    ("other horizon", lambda meta, npz: _rewrite(meta, npz, arrays={**_arrays(npz),
                                                                     "mpc_inputs": _arrays(npz)["mpc_inputs"][:, :5]}),
     "is damaged", "its arrays have horizon 5, the config 20"),
    ("diverged_at out of range", lambda meta, npz: _rewrite(meta, npz, edit=lambda p: p.update(diverged_at=31)),
     "is damaged", "diverged_at is 31"),
    ("diverged_at a bool", lambda meta, npz: _rewrite(meta, npz, edit=lambda p: p.update(diverged_at=True)),
     "is damaged", "diverged_at is True"),
    ("episodes", lambda meta, npz: _rewrite(meta, npz, edit=lambda p: p.update(episodes=2)), "is damaged",
     "episodes is 2"),
    ("rms a string", lambda meta, npz: _rewrite(meta, npz, edit=lambda p: p.update(episode_rms_tracking=["0.1"])),
     "is damaged", "episode_rms_tracking[0] is '0.1'"),
    ("run_s negative", lambda meta, npz: _rewrite(meta, npz, edit=lambda p: p.update(run_s=-1.0)), "is damaged",
     "run_s is -1.0"),
    ("qp_fallbacks negative", lambda meta, npz: _rewrite(meta, npz, edit=lambda p: p.update(qp_fallbacks=-1)),
     "is damaged", "qp_fallbacks is -1"),
    ("an event a list", lambda meta, npz: _rewrite(meta, npz, edit=lambda p: p.update(events=[[1, 2]])), "is damaged",
     "events[0] is a list, not an object"),
    ("an unknown field", lambda meta, npz: _rewrite(meta, npz, edit=lambda p: p.update(extra=1)), "is damaged",
     "its metadata has the fields"),
    ("x beyond divergence", lambda meta, npz: _rewrite(meta, npz, arrays={**_arrays(npz), "x": _arrays(npz)["x"] * 1e12}),
     "is damaged", "x holds values that are not finite (or beyond the divergence limit)"),
]


def _envelope(meta: Path, **changes) -> None:
    env = json.loads(meta.read_text())
    for k, v in changes.items():
        if k.startswith("payload_"):
            env["payload"][k[len("payload_"):]] = v
        else:
            env[k] = v
    meta.write_text(json.dumps(env))


CASES = [(fn.__name__, fn, None, None) for fn in TAMPER] + [(name, fn, what, why) for name, fn, what, why in MORE]


@pytest.mark.parametrize("name, tamper, what, why", CASES, ids=[c[0] for c in CASES])
def test_a_bad_saved_run_is_noted_deleted_and_recomputed_and_never_poisons_a_rerun(cache_b, runs_b, name, tamper,
                                                                                     what, why):
    cache, notes = cache_b
    task = Task("deep", 0)
    cache.put(task, runs_b[0])
    meta, npz = _paths(cache.folder, cache.key, 0)
    said = tamper(meta, npz)
    why = why or said
    with _no_hang():
        assert cache.saved(["deep"], 1) == 0
        assert cache.get(task) is None  # not used: the Monte Carlo recomputes it
    assert len(notes) == 1, notes
    m = NOTE.match(notes[0])
    assert m and m["run"] == "0" and m["why"].startswith(why), (notes[0], why)
    if what:
        assert m["what"] == what, notes[0]
    assert "\n" not in notes[0]
    assert not os.path.lexists(meta) and not os.path.lexists(npz), "the bad entry is left in .runs"
    # The recomputed run is saved again and reused by the next rerun, without a word.
    cache.put(task, runs_b[0])
    _same_run(cache.get(task), runs_b[0])
    assert len(notes) == 1


def test_an_interrupted_save_leaves_an_npz_alone_which_is_removed_quietly(cache_b, runs_b):
    cache, notes = cache_b
    cache.put(Task("deep", 0), runs_b[0])
    meta, npz = _paths(cache.folder, cache.key, 0)
    meta.unlink()  # killed between the two writes: the .npz is written first
    assert cache.saved(["deep"], 1) == 0 and notes == [] and not npz.exists()


# --------------------------------------------------------------------------- the proof, one case at a time


def _proof_edit(path_in_payload, value):
    def edit(path: Path, proof_a: bytes) -> str:
        env = json.loads(path.read_text())
        node = env["payload"]
        for k in path_in_payload[:-1]:
            node = node[k]
        node[path_in_payload[-1]] = value
        path.write_text(json.dumps(env, allow_nan=True))
        return "content checksum differs"
    return edit


def _proof_of_a(path: Path, proof_a: bytes) -> str:
    path.write_bytes(proof_a)
    return "saved for another config: config hash differs"


def _proof_of_a_relabelled(path: Path, proof_a: bytes) -> str:
    """A's proof in an envelope rewritten to name B's job: only the proof's own header gives it away."""
    env_b, env_a = json.loads(path.read_text()), json.loads(proof_a)
    env_b["payload"], env_b["sha256"] = env_a["payload"], env_a["sha256"]
    path.write_text(json.dumps(env_b, allow_nan=True))
    return "a proof of another config: its header's config hash differs"


def _proof_not_a_proof(path: Path, proof_a: bytes) -> str:
    env = json.loads(path.read_text())
    env["payload"] = {"header": env["payload"]["header"]}
    env["sha256"] = sha256_hex(canonical_json(env["payload"], allow_nan=True))
    path.write_text(json.dumps(env))
    return "not a proof this code reads: KeyError"


def _proof_envelope(**changes):
    def edit(path: Path, proof_a: bytes) -> str:
        env = json.loads(path.read_text())
        env.update(changes)
        path.write_text(json.dumps(env, allow_nan=True))
        return {"controllers": "saved for controllers tube,deep, this job runs deep",
                "code": "saved by other code: code fingerprint differs",
                "schema": "saved in another format"}[next(iter(changes))]
    return edit


def _proof_fifo(path: Path, proof_a: bytes) -> str:
    path.unlink()
    os.mkfifo(path)
    return "not a file"


def _proof_dev_zero(path: Path, proof_a: bytes) -> str:
    path.unlink()
    path.symlink_to("/dev/zero")
    return "not a file"


def _proof_truncated(path: Path, proof_a: bytes) -> str:
    path.write_bytes(path.read_bytes()[:1000])
    return "not valid JSON"


def _proof_old_format(path: Path, proof_a: bytes) -> str:
    path.write_text(json.dumps(json.loads(path.read_text())["payload"], allow_nan=True))  # a bare proof, as saved before
    return "not a saved entry of this tool (no envelope)"


PROOF_CASES = {
    "one word: direct.verdict certified": _proof_edit(("direct", "verdict"), "certified"),
    "one number: w_prime_max 1e-7": _proof_edit(("bounds", "w_prime_max"), 1e-7),
    "another config's proof under this key": _proof_of_a,
    "another config's proof relabelled": _proof_of_a_relabelled,
    "a checksummed payload that is no proof": _proof_not_a_proof,
    "other controllers": _proof_envelope(controllers=["tube", "deep"]),
    "other code": _proof_envelope(code="0" * 64),
    "another schema": _proof_envelope(schema="deepmpc-verify/saved-proof/v0"),
    "a fifo": _proof_fifo,
    "a link to /dev/zero": _proof_dev_zero,
    "truncated": _proof_truncated,
    "the format before envelopes": _proof_old_format,
}


@pytest.fixture
def counted_prove(monkeypatch, proved_b):
    """``pipeline.prove`` replaced by the proof B always gets (computed once), counting the calls."""
    calls = []

    def prove(plan):
        calls.append(plan)
        return pipeline.Certificate(data=json.loads(proved_b.to_json()), proof=proved_b.proof, plan=plan,
                                    timings=dict(proved_b.timings))

    monkeypatch.setattr(pipeline, "prove", prove)
    return calls


class _Notes(pipeline.Reporter):
    def __init__(self) -> None:
        self.lines: list[str] = []

    def note(self, text: str) -> None:
        self.lines.append(text)


def test_a_clean_saved_proof_is_reused(job_b, saved_b, proved_b, counted_prove, tmp_path):
    cfg, plan, names = job_b
    out = tmp_path / "out"
    shutil.copytree(saved_b[0], out)
    notes = _Notes()
    proved, resumed = pipeline._prove_or_resume(plan, pipeline.run_cache(out, cfg, names), notes)
    assert resumed and counted_prove == []
    assert proved.to_json() == proved_b.to_json()
    assert notes.lines == [f"resuming: the proof saved in {out / '.runs'} is used (not proved again)"]


@pytest.mark.parametrize("case", list(PROOF_CASES))
def test_a_bad_saved_proof_is_noted_deleted_and_proved_again(job_b, saved_b, proved_b, proof_a, counted_prove, tmp_path,
                                                              case):
    cfg, plan, names = job_b
    out = tmp_path / "out"
    shutil.copytree(saved_b[0], out)
    cache = pipeline.run_cache(out, cfg, names)
    why = PROOF_CASES[case](cache.proof_path, proof_a)
    notes = _Notes()
    with _no_hang():
        proved, resumed = pipeline._prove_or_resume(plan, cache, notes)
    assert not resumed and len(counted_prove) == 1
    assert proved.to_json() == proved_b.to_json()
    assert len(notes.lines) == 1, notes.lines
    m = PROOF_NOTE.match(notes.lines[0])
    assert m and m["path"] == str(cache.proof_path) and m["why"].startswith(why), (notes.lines[0], why)
    # The bad file is gone; the new proof is saved in its place and reused by the next rerun.
    assert cache.proof_path.is_file() and not cache.proof_path.is_symlink()
    assert json.loads(cache.proof_path.read_text(), parse_constant=float)["schema"] == PROOF_SCHEMA
    again, resumed = pipeline._prove_or_resume(plan, pipeline.run_cache(out, cfg, names), _Notes())
    assert resumed and len(counted_prove) == 1 and again.to_json() == proved_b.to_json()


# --------------------------------------------------------------------------- an unreadable .runs: exit 2, one line


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def no_work(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("work started although .runs cannot be read")

    monkeypatch.setattr(pipeline, "design", forbidden)
    monkeypatch.setattr(pipeline, "prove", forbidden)


@pytest.mark.parametrize("denied", ["listdir", "open"])
def test_an_unreadable_or_unwritable_runs_folder_is_exit_2_with_one_line_before_any_work(configs, tmp_path, monkeypatch,
                                                                                          capsys, no_work, denied):
    out = tmp_path / "out"
    runs = out / ".runs"
    runs.mkdir(parents=True)
    real_listdir, real_open = os.listdir, os.open

    def listdir(path="."):
        if Path(os.fsdecode(path)) == runs:
            raise PermissionError(13, "Permission denied", str(path))
        return real_listdir(path)

    def open_(path, flags, *args, **kwargs):
        p = Path(os.fsdecode(path))
        if p.parent == runs or p == runs:
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, flags, *args, **kwargs)

    if denied == "listdir":
        monkeypatch.setattr(os, "listdir", listdir)
    else:
        monkeypatch.setattr(os, "open", open_)
    code = cli.main(["certify", str(configs[0]), "--out", str(out), "--runs", "1", "--workers", "1", "--quiet"])
    assert code == 2
    line = _one_line(capsys)
    verb = "read" if denied == "listdir" else "write in"
    assert line == (f"error: {runs}: cannot {verb} the folder of saved runs (Permission denied); "
                    "fix its permissions or remove it"), line


def test_the_api_refuses_an_unreadable_runs_folder_too(configs, tmp_path, monkeypatch, no_work):
    from deepmpc_verify.config import ConfigError

    runs = tmp_path / "out" / ".runs"
    runs.mkdir(parents=True)
    real = os.listdir
    monkeypatch.setattr(os, "listdir", lambda p=".": (_ for _ in ()).throw(PermissionError(13, "Permission denied"))
                        if Path(os.fsdecode(p)) == runs else real(p))
    with pytest.raises(ConfigError, match=r"\.runs: cannot read the folder of saved runs"):
        pipeline.certify(configs[0], runs=1, out=tmp_path / "out", workers=1)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a chmod 000 folder (the monkeypatched tests cover it)")
def test_a_chmod_000_runs_folder_is_exit_2_with_one_line(configs, tmp_path):
    out = tmp_path / "out"
    (out / ".runs").mkdir(parents=True)
    (out / ".runs").chmod(0)
    try:
        res = subprocess.run([sys.executable, "-m", "deepmpc_verify.cli", "certify", str(configs[0]), "--out", str(out),
                              "--runs", "1", "--workers", "1", "--quiet"], capture_output=True, text=True, timeout=120)
    finally:
        (out / ".runs").chmod(0o755)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and ".runs: cannot read the folder of saved runs" in lines[0], res.stderr


def test_one_word_edited_in_the_saved_proof_is_proved_again_and_the_clean_runs_are_reused(configs, saved_b, clean_b,
                                                                                             tmp_path):
    """Through the CLI: ``direct.verdict: certified`` in B's saved proof (B exits 1) does not make it exit 0."""
    code, certificate = clean_b
    src, key = saved_b
    out = tmp_path / "out"
    shutil.copytree(src, out)
    path = out / ".runs" / f"{key}.proof.json"
    env = json.loads(path.read_text())
    assert env["payload"]["direct"]["verdict"] != "certified"
    env["payload"]["direct"]["verdict"] = "certified"
    path.write_text(json.dumps(env))

    res = _certify(configs[1], out)
    assert res.returncode == code == 1, res.stderr
    assert (out / "certificate.json").read_bytes() == certificate
    notes = [ln for ln in res.stderr.splitlines() if ln.startswith("note: ")]
    assert notes == [f"note: {path}: the saved proof does not match this job (content checksum differs): proved again"]
    assert f"resuming: {RUNS} of {RUNS} runs are saved in {out / '.runs'}" in res.stderr
    assert json.loads((out / "run.json").read_text())["timings"]["proof_passes"] == 1

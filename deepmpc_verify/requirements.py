"""What must be certified for ``certify`` to exit 0 (``--require safety|all|NAME,...``).

A requirement is a list of *items*; an item is one condition of the
certificate or a choice of conditions (``proposition1 or
direct_invariance``: either certified will do). On top of the items, every
requirement asks for no defect: no certified claim violated in simulation,
no sound side beaten by its own witness (tripwire breach), no diverged run.

- ``all``: the paper's conditions, ``assumption1``, ``assumption2``,
  ``assumption3``, ``proposition1``, ``theorem1`` (the certificate's
  ``all_certified``);
- ``safety`` (the default): ``assumption1``, ``assumption2``, the
  tightening when a tube is derived (``mpc.tightening: rpi``: the
  ``tightening`` condition, or without it ``sets.tightening`` feasible and
  proven), ``proposition1 or direct_invariance`` (a route that keeps the
  state in ``X`` once it has entered the route's set), and ``transient``:
  for every run of the certified controller the steps before that entry are
  proven too, from ``t = 0`` (``conditions.transient``). Met, it says: from
  each simulated start, for every admissible disturbance, ``x_t`` stays in
  ``X`` and ``u_t`` in ``U`` at every ``t >= 0``;
- ``eventual``: ``safety`` without ``transient``. It says less: *once* a
  run's state has entered the route's set (an entry observed in simulation,
  not proven), it stays in ``X``; nothing is said about the steps before.
  Never the default;
- ``NAME,...``: those conditions (the keywords may be listed too).

A condition missing from the certificate is not certified.
"""

from __future__ import annotations

from .config import ConfigError

__all__ = ["CONDITIONS", "KEYWORDS", "PAPER_CONDITIONS", "evaluate", "parse"]

CERTIFIED = "certified"

#: The paper's conditions (``--require all``).
PAPER_CONDITIONS = ("assumption1", "assumption2", "assumption3", "proposition1", "theorem1")
#: Every condition ``--require`` may name.
CONDITIONS = PAPER_CONDITIONS + ("theorem1_strengthened", "direct_invariance", "tightening", "transient")
KEYWORDS = ("safety", "all", "eventual")
#: ``sets.tightening.method`` of a derived tube (then ``safety`` requires the ``tightening`` condition):
#: ``mpc.tightening: rpi`` gives the RPI tube of a linear prior, a Lipschitz tube for a nonlinear one.
TUBE_METHODS = ("rpi", "lipschitz")

#: Which alternatives an item of ``eventual`` accepts; ``safety`` adds the transient of every run.
_EVENTUAL = (("assumption1",), ("assumption2",), ("tightening",), ("proposition1", "direct_invariance"))
_SAFETY = _EVENTUAL + (("transient",),)


def valid_names() -> str:
    # The keywords of the first releases first, then the conditions, then the later keyword (a stable prefix).
    return ", ".join(KEYWORDS[:2] + CONDITIONS + KEYWORDS[2:])


def parse(spec: str | None) -> str:
    """``spec`` checked and written canonically (names stripped, duplicates dropped); ``None`` is ``safety``.

    Raises
    ------
    ConfigError
        An empty spec or an unknown name (one line listing the valid names).
    """
    if spec is None:
        return "safety"
    if not isinstance(spec, str):
        raise ConfigError(f"--require: expected a string, got {type(spec).__name__}; valid: {valid_names()}")
    names = [n.strip() for n in spec.split(",")]
    if not any(names) or not all(names):
        raise ConfigError(f"--require: empty name in {spec!r}; valid: {valid_names()}")
    bad = [n for n in names if n not in KEYWORDS + CONDITIONS]
    if bad:
        raise ConfigError(f"--require: unknown {', '.join(repr(n) for n in bad)}; valid: {valid_names()}")
    return ",".join(dict.fromkeys(names))


def _items(cert: dict, spec: str) -> tuple[list[tuple[str, ...]], list[str]]:
    """The required items of ``spec`` for this certificate, and notes on what is not required and why."""
    items: list[tuple[str, ...]] = []
    notes: list[str] = []
    for name in spec.split(","):
        if name == "all":
            items += [(n,) for n in PAPER_CONDITIONS]
        elif name in ("safety", "eventual"):
            method = cert.get("sets", {}).get("tightening", {}).get("method")
            for alt in (_SAFETY if name == "safety" else _EVENTUAL):
                if alt == ("tightening",) and method not in TUBE_METHODS:
                    notes.append(f"tightening not required: mpc.tightening is {method} (no tube is derived)")
                    continue
                items.append(alt)
        else:
            items.append((name,))
    return list(dict.fromkeys(items)), notes


def _verdict(cert: dict, name: str) -> str:
    """The verdict of a condition; for ``tightening`` without that condition, from ``sets.tightening``."""
    cond = cert.get("conditions", {}).get(name)
    if cond is not None:
        return str(cond.get("verdict"))
    if name == "tightening":
        t = cert.get("sets", {}).get("tightening", {})
        rpi = cert.get("sets", {}).get("Z", {}).get("rpi_verification", {}).get("condition_holds", True)
        return CERTIFIED if (t.get("feasible") and t.get("proven", True) is not False and rpi) else "not proven"
    return "not in the certificate"


def _defect_checks(cert: dict) -> dict[str, str | None]:
    """``{check: why it fails, or None}`` of the checks every requirement includes."""
    sim = cert.get("simulation", {})
    defects = list(sim.get("defects", []))
    breaches = sorted(cert.get("tripwire", {}).get("breaches", {}))
    diverged = sim.get("diverged_runs", {})
    return {
        "no defect": f"certified claims violated: {', '.join(defects)}" if defects else None,
        "no tripwire breach": f"sound sides beaten by witnesses: {', '.join(breaches)}" if breaches else None,
        "no diverged run": ("diverged: " + "; ".join(f"{n} runs {r}" for n, r in diverged.items())) if diverged else None,
    }


def evaluate(cert: dict, spec: str | None = "safety") -> dict:
    """The requirement ``spec`` judged on the certificate ``cert`` (``certificate.json``).

    Returns
    -------
    dict
        ``{"spec", "conditions", "status", "also", "notes", "satisfied", "unmet"}``:
        ``conditions`` the required items (``"a or b"`` for a choice),
        ``status`` each item's verdict (``"certified"`` when met), ``also`` the
        defect checks every requirement includes, ``unmet`` the items and
        checks that fail (``"name: why"``), ``satisfied`` whether none does.
    """
    spec = parse(spec)
    items, notes = _items(cert, spec)
    status, unmet = {}, []
    for alt in items:
        label = " or ".join(alt)
        verdicts = {n: _verdict(cert, n) for n in alt}
        ok = any(v == CERTIFIED for v in verdicts.values())
        status[label] = CERTIFIED if ok else (verdicts[alt[0]] if len(alt) == 1
                                               else ", ".join(f"{n} {v}" for n, v in verdicts.items()))
        if not ok:
            why = cert.get("conditions", {}).get(label, {}).get("reason") if label == "transient" else None
            unmet.append(f"{label}: {status[label]}" + (f" ({why})" if why else ""))
    checks = _defect_checks(cert)
    unmet += [f"{name}: {why}" for name, why in checks.items() if why is not None]
    return {"spec": spec, "conditions": [" or ".join(a) for a in items], "status": status, "also": list(checks),
            "notes": notes, "satisfied": not unmet, "unmet": unmet}

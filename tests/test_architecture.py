"""The architecture, checked on the source text (``ast``; nothing of the project is imported).

- no import cycles among the modules of ``controller``, ``certificates`` and ``deepmpc_verify``
  (every import in a file counts, including the lazy ones inside functions);
- layering: ``controller`` < ``certificates`` < ``deepmpc_verify``;
- the CLI is thin: it talks to the stages (``pipeline``) and a few helpers only;
- the stages do not ask which kind of prior they hold: only ``certificates/priors.py`` and
  ``deepmpc_verify/config.py`` tell the kinds apart;
- no submodule of ``deepmpc_verify`` has the name of one of its exported functions (importing it
  would rebind ``deepmpc_verify.<name>`` to the module).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("controller", "certificates", "deepmpc_verify")


@dataclass(frozen=True)
class Import:
    """One imported module: ``target`` (absolute dotted name), from ``module`` at ``line``."""

    module: str
    target: str
    line: int
    #: The names taken from ``target`` (``from target import a, b``), or None when the module itself is bound.
    names: tuple[str, ...] | None
    #: The name the module object is bound to in the importing file (None for ``from target import names``).
    bound: str | None = None

    def where(self) -> str:
        return f"{module_file(self.module)}:{self.line}"


def project_modules(root: Path = ROOT) -> dict[str, Path]:
    """``{dotted module name: file}`` of every module of the project packages (a package is its ``__init__``)."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = project_modules()


def module_file(name: str) -> str:
    path = MODULES.get(name)
    return str(path.relative_to(ROOT)) if path is not None else name.replace(".", "/") + ".py"


def _is_package(name: str, modules) -> bool:
    path = modules.get(name)
    return path is not None and path.name == "__init__.py"


def _resolve_relative(module: str, level: int, name: str | None, modules) -> str:
    """The absolute name of ``from <level dots><name> import ...`` written in ``module``."""
    base = module.split(".")
    if not _is_package(module, modules):
        base = base[:-1]  # a plain module: "." is its package
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join([*base, name] if name else base)


def imports_of(module: str, source: str, modules=None) -> list[Import]:
    """Every module ``source`` (the text of ``module``) imports, anywhere in the file.

    ``import a.b`` imports ``a.b``; ``from a import b`` imports ``a`` and, when
    ``a.b`` is a module, ``a.b`` too (relative imports resolved); a constant
    ``importlib.import_module("a.b")`` or ``__import__("a.b")`` counts as ``import a.b``.
    """
    modules = MODULES if modules is None else modules
    out: list[Import] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                bound = alias.asname or alias.name.split(".")[0]
                out.append(Import(module, alias.name, node.lineno, None, bound))
        elif isinstance(node, ast.ImportFrom):
            target = (_resolve_relative(module, node.level, node.module, modules) if node.level
                      else node.module)
            names = tuple(a.name for a in node.names)
            out.append(Import(module, target, node.lineno, names))
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in modules:
                    out.append(Import(module, sub, node.lineno, None, alias.asname or alias.name))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            fname = f.id if isinstance(f, ast.Name) else (f.attr if isinstance(f, ast.Attribute) else None)
            if fname in ("import_module", "__import__") and not node.args[0].value.startswith("."):
                out.append(Import(module, node.args[0].value, node.lineno, None))
    return out


def import_graph(modules=None, sources=None) -> dict[str, list[Import]]:
    """``{module: [imports of project modules]}`` (``sources`` overrides the text of some modules)."""
    modules = MODULES if modules is None else modules
    sources = sources or {}
    graph = {}
    for name, path in modules.items():
        text = sources[name] if name in sources else path.read_text(encoding="utf-8")
        graph[name] = [imp for imp in imports_of(name, text, modules)
                       if imp.target in modules and not _submodules_of_own_package(imp, modules)]
    return graph


def _submodules_of_own_package(imp: Import, modules) -> bool:
    """``from . import a, b`` (or ``from pkg import a`` inside ``pkg``) with only submodules: the package is
    already being imported, so only the submodules (their own entries) are real dependencies."""
    own = imp.module == imp.target or imp.module.startswith(imp.target + ".")
    return own and imp.names is not None and all(f"{imp.target}.{n}" in modules for n in imp.names)


def find_cycle(graph: dict[str, list[Import]]) -> list[Import] | None:
    """One import cycle as the chain of imports that closes it, or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[Import] = []

    def visit(node: str) -> list[Import] | None:
        state[node] = 1
        for imp in sorted(graph.get(node, []), key=lambda i: (i.target, i.line)):
            if imp.target == node:
                continue  # a package importing from itself
            if state.get(imp.target) == 1:
                start = next((k for k, e in enumerate(stack) if e.module == imp.target), len(stack))
                return [*stack[start:], imp]
            if imp.target not in state:
                stack.append(imp)
                found = visit(imp.target)
                if found:
                    return found
                stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def describe_cycle(cycle: list[Import]) -> str:
    chain = " -> ".join([cycle[0].module, *(i.target for i in cycle)])
    steps = "; ".join(f"{i.where()} imports {i.target}" for i in cycle)
    return f"import cycle {chain} ({steps})"


def all_imports(package: str, sources=None) -> list[Import]:
    """Every import (of anything) in the modules of ``package`` (``sources`` overrides the text of some)."""
    sources = sources or {}
    return [imp for name, path in MODULES.items() if _in(name, package)
            for imp in imports_of(name, sources[name] if name in sources else path.read_text(encoding="utf-8"))]


def _in(target: str, package: str) -> bool:
    return target == package or target.startswith(package + ".")


# --------------------------------------------------------------------------- (i) no cycles


def test_the_project_modules_are_found():
    assert {"controller.system", "certificates.certificate", "certificates.priors", "deepmpc_verify.pipeline",
            "deepmpc_verify.cli", "deepmpc_verify"} <= set(MODULES)


def test_no_import_cycles():
    cycle = find_cycle(import_graph())
    assert cycle is None, describe_cycle(cycle)


# --------------------------------------------------------------------------- (ii) layering


LAYERS = {"controller": ("certificates", "deepmpc_verify"), "certificates": ("deepmpc_verify",)}


def layering_violations(sources=None) -> list[str]:
    bad = []
    for package, above in LAYERS.items():
        for imp in all_imports(package, sources):
            for upper in above:
                if _in(imp.target, upper):
                    bad.append(f"{imp.where()}: {package} imports {imp.target} ({upper} is a layer above {package})")
    return bad


def test_layering():
    bad = layering_violations()
    assert not bad, "layering broken:\n" + "\n".join(bad)


# --------------------------------------------------------------------------- (iii) a thin CLI


CLI = "deepmpc_verify.cli"
#: The stages (``pipeline``) and a few helpers; ``reporting`` and ``simulation`` are the modules of the
#: ``report`` and ``simulate`` stages (renamed so that they do not shadow the package's stage functions).
CLI_MAY_IMPORT = {f"deepmpc_verify.{m}" for m in ("pipeline", "progress", "config", "build", "reporting", "simulation",
                                                                 "frontier")}
FROM_BUILD = {"DesignFailure"}


def _dotted(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value)
        return f"{base}.{node.attr}" if base else None
    return None


def cli_violations(source: str | None = None) -> list[str]:
    source = MODULES[CLI].read_text(encoding="utf-8") if source is None else source
    imps = imports_of(CLI, source)
    bad = []
    for imp in imps:
        if _in(imp.target, "certificates") or _in(imp.target, "controller"):
            bad.append(f"{imp.where()}: the CLI imports {imp.target} (it may only talk to deepmpc_verify)")
        elif _in(imp.target, "deepmpc_verify") and imp.target not in CLI_MAY_IMPORT:
            if imp.names is not None and all(f"{imp.target}.{n}" in MODULES for n in imp.names):
                continue  # ``from . import pipeline``: each submodule is checked on its own entry
            bad.append(f"{imp.where()}: the CLI imports {imp.target}"
                       + (f" ({', '.join(imp.names)})" if imp.names else "")
                       + f"; allowed: {', '.join(sorted(CLI_MAY_IMPORT))}")
    build = "deepmpc_verify.build"
    bound = set()
    for imp in imps:
        if imp.target != build:
            continue
        if imp.names is not None:
            extra = sorted(set(imp.names) - FROM_BUILD)
            if extra:
                bad.append(f"{imp.where()}: the CLI imports {', '.join(extra)} from {build} (only DesignFailure)")
        else:
            bound.add(imp.bound if imp.bound != "deepmpc_verify" else build)
    if bound:  # the module object itself: every use must be <module>.DesignFailure
        tree = ast.parse(source)
        parents = {id(c): p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
        for node in ast.walk(tree):
            name = _dotted(node)
            if name not in bound:
                continue
            parent = parents.get(id(node))
            if not (isinstance(parent, ast.Attribute) and parent.attr in FROM_BUILD):
                use = f"{name}.{parent.attr}" if isinstance(parent, ast.Attribute) else name
                bad.append(f"{module_file(CLI)}:{node.lineno}: the CLI uses {use} (from {build} only DesignFailure)")
    return list(dict.fromkeys(bad))


def test_cli_talks_to_the_stages_only():
    bad = cli_violations()
    assert not bad, "the CLI is not thin:\n" + "\n".join(bad)


# --------------------------------------------------------------------------- (iv) the kind of prior


#: The stage modules (``simulation`` and ``reporting`` hold the ``simulate`` and ``report`` stages).
STAGES = [f"deepmpc_verify/{m}.py" for m in ("pipeline", "build", "claims", "observed", "simulation", "montecarlo",
                                             "reporting")] + ["certificates/certificate.py"]
#: Where the kinds of prior are told apart (not checked; listed for the failure message).
KIND_AWARE = ("certificates/priors.py", "deepmpc_verify/config.py")


def _names_in(node: ast.AST) -> list[str]:
    """The (dotted) names a type argument of ``isinstance`` refers to."""
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return [n for e in node.elts for n in _names_in(e)]
    if isinstance(node, ast.BinOp):  # X | Y
        return _names_in(node.left) + _names_in(node.right)
    name = _dotted(node)
    return [name] if name else []


def prior_kind_checks(path: str, source: str) -> list[str]:
    bad = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr == "nonlinear":
            bad.append(f"{path}:{node.lineno}: {_dotted(node) or '<expr>.nonlinear'} (asks which kind of prior)")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            fn, args = node.func.id, node.args
            if fn in ("isinstance", "issubclass") and len(args) == 2:
                priors = [n for n in _names_in(args[1]) if "Prior" in n]
                if priors:
                    bad.append(f"{path}:{node.lineno}: {fn}(..., {', '.join(priors)})")
            elif fn in ("getattr", "hasattr") and len(args) >= 2 and isinstance(args[1], ast.Constant) \
                    and args[1].value == "nonlinear":
                bad.append(f"{path}:{node.lineno}: {fn}(..., 'nonlinear') (asks which kind of prior)")
        elif isinstance(node, ast.Compare):  # type(x) is LinearPrior
            sides = [node.left, *node.comparators]
            if any(isinstance(s, ast.Call) and isinstance(s.func, ast.Name) and s.func.id == "type" for s in sides):
                priors = [n for s in sides for n in _names_in(s) if "Prior" in n]
                if priors:
                    bad.append(f"{path}:{node.lineno}: type(...) compared with {', '.join(priors)}")
    return sorted(bad, key=lambda b: int(b.split(":")[1]))


def test_stages_do_not_ask_which_kind_of_prior():
    missing = [p for p in STAGES if not (ROOT / p).is_file()]
    assert not missing, f"stage modules not found (renamed? update STAGES): {', '.join(missing)}"
    bad = [b for path in STAGES for b in prior_kind_checks(path, (ROOT / path).read_text(encoding="utf-8"))]
    assert not bad, ("the kind of prior is told apart outside " + " and ".join(KIND_AWARE)
                     + " (ask the Prior instead):\n" + "\n".join(bad))


# --------------------------------------------------------------------------- the package's names


def exported_names(source: str) -> list[str]:
    """The names in the literal ``__all__`` of a module's source."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            return [e.value for e in node.value.elts if isinstance(e, ast.Constant)]
    return []


def test_no_submodule_shadows_an_exported_name():
    """``deepmpc_verify/simulate.py`` would turn ``deepmpc_verify.simulate`` into a module once imported."""
    names = exported_names(MODULES["deepmpc_verify"].read_text(encoding="utf-8"))
    assert {"certify", "design", "prove", "simulate", "judge", "report"} <= set(names)
    bad = [f"{module_file(f'deepmpc_verify.{n}')} shadows deepmpc_verify.{n} (exported in __all__) once imported"
           for n in names if f"deepmpc_verify.{n}" in MODULES]
    assert not bad, "\n".join(bad)

"""One vocabulary: each choice (policies, equipage, delay names, dynamics, solvers, variants, ...),
the turn-rate limit and the logic presets are written once (bus_schemas/vocabulary.py,
bus_schemas/presets), and every module of the project imports them from there."""
from __future__ import annotations

import ast
import math
import sys
from pathlib import Path

import pytest

from bus_schemas import vocabulary as vocab

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agent", "world", "daa", "bus_schemas")
HOME = ROOT / "bus_schemas" / "vocabulary.py"
CHOICES = {name: set(getattr(vocab, name)) for name in (
    "POLICIES", "EQUIPAGES", "DELAY_NAMES", "DYNAMICS", "SOLVERS", "VARIANTS", "REFERENCES", "MULTI_THREAT_MODES",
    "CLOCKS", "ZENOH_MODES", "SITL_HOSTINGS")}


def _sources():
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            if f != HOME:
                yield f, ast.parse(f.read_text(), str(f))


def _strings(node) -> list[str] | None:
    elts = getattr(node, "elts", None)
    if elts is None or not all(isinstance(e, ast.Constant) and isinstance(e.value, str) for e in elts):
        return None
    return [e.value for e in elts]


def _spelled_out() -> list[str]:
    """Every literal tuple, list or set of two or more strings of one choice, outside vocabulary.py."""
    hits = []
    for f, tree in _sources():
        for node in ast.walk(tree):
            if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
                values = _strings(node)
                if values and len(set(values)) >= 2:
                    for name, allowed in CHOICES.items():
                        if set(values) <= allowed:
                            hits.append(f"{f.relative_to(ROOT)}:{node.lineno}: {values} spells out {name}")
    return hits


def _turn_rate_limits() -> list[str]:
    """``radians(2.0)`` or ``2 * DEG`` outside vocabulary.py: the 2 deg/s limit written again."""
    hits = []
    for f, tree in _sources():
        for node in ast.walk(tree):
            two = None
            if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "radians" \
                    and node.args and isinstance(node.args[0], ast.Constant):
                two = node.args[0].value
            elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult) and isinstance(node.left, ast.Constant) \
                    and getattr(node.right, "id", "") == "DEG":
                two = node.left.value
            if two == 2:
                hits.append(f"{f.relative_to(ROOT)}:{node.lineno}: the 2 deg/s turn-rate limit")
    return hits


def test_no_choice_is_spelled_out_twice():
    assert _spelled_out() == []


def test_the_turn_rate_limit_is_written_once():
    assert vocab.MAX_TURN_RATE_RAD == math.radians(vocab.MAX_TURN_RATE_DEG) == 2.0 * math.pi / 180.0
    assert _turn_rate_limits() == []


def test_the_checks_see_what_they_look_for(tmp_path, monkeypatch):
    # the two scans find a choice and the limit written out, so an empty result above means something
    bad = tmp_path / "agent"
    bad.mkdir()
    (bad / "bad.py").write_text('import math\nP = ("common", "delay")\nU = math.radians(2.0)\nV = 2 * DEG\n')
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert [h.split(": ", 1)[1] for h in _spelled_out()] == ["['common', 'delay'] spells out POLICIES"]
    assert len(_turn_rate_limits()) == 2


def test_the_presets_are_data_files_and_name_registered_logics():
    from bus_schemas.logics import PRESETS_DIR, logic_spec, preset, preset_names

    files = sorted(p.stem for p in PRESETS_DIR.glob("*.toml"))
    assert files == ["acasxu", "acasxu-coordinated", "bands", "bands-buffered", "mpc", "mpc-paper", "mvp"]
    for name in files:
        p = preset(name)
        assert p.resolved_policy() in vocab.POLICIES and logic_spec(p.logic).name == p.logic
        p.resolved_settings()  # valid settings
    assert set(files) <= set(preset_names())


@pytest.mark.parametrize("module", ["daa.cli", "world.main", "agent.main", "world.sitl.main"])
def test_every_command_uses_the_one_exit_code_table(module):
    from bus_schemas import exit_codes

    text = (ROOT / (module.replace(".", "/") + ".py")).read_text()
    codes = {c for c, _ in exit_codes.TABLE}
    assert codes == {0, 1, 2, 3, 4, 130, 143}
    # no command defines an exit-code constant of its own
    tree = ast.parse(text)
    own = [t.id for n in ast.walk(tree) if isinstance(n, ast.Assign) for t in n.targets
           if isinstance(t, ast.Name) and t.id.startswith("EXIT_") and isinstance(n.value, ast.Constant)]
    assert own == [], own

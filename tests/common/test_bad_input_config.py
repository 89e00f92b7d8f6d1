"""Configuration files with errors: whatever value sits in whatever field of
``a3cqp.yaml``, the file loads or :class:`ConfigError` names the field; every list keeps its
length; a damaged file is a clear error, never a traceback."""

from __future__ import annotations

import dataclasses
import re
from typing import get_type_hints

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.common import config as config_module
from services.common.config import ConfigError, load_config


def fields(cls=None, prefix=""):
    """(dotted path, metadata, default) of every leaf field of every section."""
    if cls is None:
        load_config()  # registers every section
        for name, section in config_module._SECTIONS.items():
            yield from fields(section, name)
        return
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        path = f"{prefix}.{f.name}"
        if dataclasses.is_dataclass(hints[f.name]):
            yield from fields(hints[f.name], path)
        else:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            yield path, dict(f.metadata), default


FIELDS = list(fields())
LISTS = [(path, meta, default) for path, meta, default in FIELDS if meta.get("length")]


def nested(path: str, value) -> dict:
    doc: dict = {}
    node = doc
    *parents, leaf = path.split(".")
    for name in parents:
        node = node.setdefault(name, {})
    node[leaf] = value
    return doc


def write(tmp_path, doc) -> str:
    path = tmp_path / "a3cqp.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_every_fixed_size_list_is_declared():
    names = {path for path, _meta, _default in LISTS}
    assert {"robot.tau_max", "robot.q_ready", "controller.fd_max", "controller.fallback_damping",
            "controller.q_posture", "sim.peg.hole_xy", "agents.blend_weights"} <= names


@pytest.mark.parametrize("path, meta, default", LISTS, ids=[p for p, _m, _d in LISTS])
def test_a_list_of_the_wrong_length_names_the_field(tmp_path, path, meta, default):
    wrong = max(meta["length"]) + 1
    item = default[0] if default else (meta["lo"] if meta["lo"] is not None else 0.0)
    with pytest.raises(ConfigError, match=re.escape(path) + r": expected a list of .* values, got"):
        load_config(write(tmp_path, nested(path, [item] * wrong)))


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30), st.text(max_size=6),
                     st.floats(allow_nan=True, allow_infinity=True))
_values = st.recursive(_scalars, lambda inner: st.one_of(st.lists(inner, max_size=8),
                                                         st.dictionaries(st.text(max_size=6), inner,
                                                                         max_size=4)), max_leaves=12)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(choice=st.sampled_from(FIELDS), value=_values)
def test_any_value_in_any_field_loads_or_names_the_field(tmp_path, choice, value):
    path = choice[0]
    try:
        load_config(write(tmp_path, nested(path, value)))
    except ConfigError as exc:
        assert str(exc).startswith(path), (path, str(exc))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=_values)
def test_any_document_loads_or_is_a_config_error(tmp_path, doc):
    try:
        load_config(write(tmp_path, doc))
    except ConfigError:
        pass


@pytest.mark.parametrize("content, message", [
    (b"\xff\xfe\x00 not text", "cannot be read"),
    (b"- a\n- list\n", "the top level must be a mapping"),
    (b"sim:\n  peg: 3\n", r"sim\.peg: expected a mapping"),
    (b"clock:\n  dt: 1.0e+400\n", r"clock\.dt: must be finite"),
    (b"controller:\n  kp: 100000000000000000000000000000000000000000000000000000000000000000000000000000000"
     b"00000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000"
     b"00000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000"
     b"000000000000000000000000000000000000000000000000000000000000000000000000000000000\n",
     r"controller\.kp: must be finite"),
    (b"1: 2\nbus: {3: 4}\n", r"unknown section\(s\)"),
])
def test_damaged_files_are_clear_errors(tmp_path, content, message):
    path = tmp_path / "a3cqp.yaml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_a_folder_is_no_config_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot be read"):
        load_config(tmp_path)

"""The generated references say what the code accepts: every scenario and wiring key the loaders
take is documented, with a meaning, and nothing else is; the architecture page names every part
of the package; the README stays short and reaches the five tasks' pages in one click."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from snake_hil.scenario import ScenarioError
from snake_hil.scenario.keys import scenario_keys
from snake_hil.scenario.loading import scenario_from_dict
from snake_hil.wire.wiring import WiringError, load_any_wiring
from tests.docs.pages import DOCS, ROOT

sys.path.insert(0, str(DOCS / "_ext"))
from snake_hil_docs import write_generated


def accepted_keys(data: dict, table: str | None, load) -> set[str]:  # type: ignore[no-untyped-def]
    """The keys a loader takes in ``table`` (None: the top level), as its refusal of an unknown key
    lists them -- the loader's word, not the reference's."""
    probe = dict(data)
    if table is None:
        probe["zz_unknown"] = 1
    elif table.startswith("[["):
        probe[table.strip("[]")] = [{**probe.get(table.strip("[]"), [{}])[0], "zz_unknown": 1}]
    else:
        probe[table.strip("[]")] = {**probe.get(table.strip("[]"), {}), "zz_unknown": 1}
    with pytest.raises((ScenarioError, WiringError)) as refused:
        load(probe)
    listed = re.search(r"known(?: keys)?: ([^)]*)\)?$", str(refused.value))
    assert listed, str(refused.value)
    return {key.strip() for key in listed.group(1).split(",")}


def documented(markdown: str) -> dict[str, set[str]]:
    """The keys of the generated Markdown reference, by table heading."""
    tables: dict[str, set[str]] = {}
    heading = ""
    for line in markdown.splitlines():
        if line.startswith("#"):
            heading = line.lstrip("#").strip().strip("`")
            tables.setdefault(heading, set())
        elif line.startswith("| `"):
            tables[heading].add(line.split("`")[1])
    return tables


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    folder = tmp_path_factory.mktemp("generated")
    return {path.stem: path.read_text(encoding="utf-8") for path in write_generated(folder)}


def test_every_scenario_key_the_loader_takes_is_documented_and_no_other(generated: dict[str, str]) -> None:
    pages = documented(generated["keys"])
    base = {"spec": 1, "robot": {"n": 6}, "faults": [{"kind": "bus_drop", "duration": 1.0}],
            "obstacles": [{"kind": "box", "at": [1.0, 1.0], "size": [0.1, 0.1, 0.1]}]}

    def load(data: dict) -> None:  # type: ignore[type-arg]
        scenario_from_dict(data, "probe.toml")

    assert pages.pop("Top level") == accepted_keys(base, None, load) - {"faults", "obstacles", "robot", "reference",
                                                                           "controller", "run", "pitch", "plant",
                                                                           "safety", "randomize"}
    for table, keys in pages.items():
        assert keys == accepted_keys(base, table, load), table
    assert set(pages) == {"[robot]", "[reference]", "[controller]", "[run]", "[pitch]", "[plant]", "[safety]",
                          "[randomize]", "[[faults]]", "[[obstacles]]"}


def test_every_scenario_key_has_a_meaning_and_its_default_loads() -> None:
    rows = scenario_keys()
    assert all(row.meaning for row in rows), [row.name for row in rows if not row.meaning]
    for row in rows:
        if not row.table.startswith("[") or row.table.startswith("[[") or row.required or row.default == "unset":
            continue
        value = tomllib.loads(f"v = {row.default}")["v"]  # the default as the reference writes it, as TOML
        section = row.table.strip("[]")
        data: dict = {"spec": 1, "robot": {"n": 6}}  # type: ignore[type-arg]
        data.setdefault(section, {})[row.key] = value
        scenario = scenario_from_dict(data, "default.toml")
        assert scenario is not None, row.name


def test_units_come_from_the_comments() -> None:
    units = {row.name: row.unit for row in scenario_keys()}
    assert units["[reference] speed"] == "m/s"
    assert units["[controller] K"] == "1/s"
    assert units["[safety] max_joint_speed"] == "rad/s"
    assert units["[run] seed"] == ""  # "[run] seed" is prose, not a unit
    assert units["[[faults]] value"] == ""  # its unit depends on the kind


def test_every_wiring_key_either_reader_takes_is_documented(generated: dict[str, str]) -> None:
    text = generated["wiring-keys"]
    dynamixel, _, canopen = text.partition("## CANopen")
    dxl, can = documented(dynamixel), documented(canopen)
    base = tomllib.loads((ROOT / "bus" / "sim6.toml").read_text(encoding="utf-8"))
    can_base = tomllib.loads((ROOT / "bus" / "sim6_canopen.toml").read_text(encoding="utf-8"))

    def load(data: dict) -> None:  # type: ignore[type-arg]
        from snake_hil.wire.canopen.wiring import can_wiring_from_dict
        from snake_hil.wire.wiring import wiring_from_dict

        if data.get("bus") == "canopen":
            can_wiring_from_dict(data, "probe.toml", WiringError)
        else:
            wiring_from_dict(data, "probe.toml")

    assert dxl["Top level"] == accepted_keys(base, None, load) - {"servo"} | {"bus"}
    assert dxl["[[servo]]"] == accepted_keys(base, "[[servo]]", load)
    assert can["Top level"] == accepted_keys(can_base, None, load) - {"drive"}
    assert can["[[drive]]"] == accepted_keys(can_base, "[[drive]]", load)


def test_the_generated_listings_are_what_check_prints(capsys: pytest.CaptureFixture[str]) -> None:
    from snake_hil.cli import main

    for flag, words in (("--keys", ["[controller]", "switch_period", "default 2"]),
                        ("--wiring-keys", ["zero_offset", "counts_per_rev"]),
                        ("--models", ["MX-64(2.0)", "mx-64-2.toml"]),
                        ("--fault-kinds", ["bus_blackout", "can_bus_off", "mocap_lost"])):
        assert main(["check", flag]) == 0
        out = capsys.readouterr().out
        for word in words:
            assert word in out, (flag, word)


def test_the_architecture_page_names_every_part_of_the_package() -> None:
    page = (DOCS / "explanation" / "architecture.md").read_text(encoding="utf-8")
    package = ROOT / "snake_hil"
    parts = [f"snake_hil/{p.name}/" for p in package.iterdir() if p.is_dir() and (p / "__init__.py").exists()]
    parts += [f"snake_hil/{p.name}" for p in package.glob("*.py") if p.name != "__init__.py"]
    missing = [part for part in parts if part not in page]
    assert not missing


def test_the_readme_is_short_and_reaches_the_five_tasks_in_one_click() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 150
    links = set(re.findall(r"\]\((docs/[^)#]+)", readme))
    for page in ("docs/tutorial/demo.md", "docs/tutorial/scenario.md", "docs/tutorial/real-robot.md",
                 "docs/howto/servo-model.md", "docs/tutorial/foxglove.md"):
        assert page in links, page
    for link in links:
        assert (ROOT / link).is_file(), link


def test_the_command_line_builds_its_parser_without_the_heavy_libraries() -> None:
    probe = ("import sys\nfrom snake_hil.cli import parser\nparser().format_help()\n"
             "print(sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'scipy', 'numba', 'pybullet', "
             "'matplotlib', 'can', 'canopen', 'dynamixel_sdk'}))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_the_loader_refuses_what_the_reference_does_not_list(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("spec = 1\nbus = \"dynamixel\"\nbaud = 1000000\nprotocol = 2\nportt = \"x\"\n[[servo]]\nid = 1\n"
                   "model = 311\njoint = \"yaw1\"\n", encoding="utf-8")
    with pytest.raises(WiringError, match="unknown key 'portt'"):
        load_any_wiring(bad)

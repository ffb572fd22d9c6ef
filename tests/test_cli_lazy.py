"""The CLI loads only what the command it runs needs (start-up is part of `gpht sim`'s
time), and its table of commands says what their modules define."""

import argparse
import importlib
import subprocess
import sys

import pytest

from planner.cli import COMMANDS, build_parser

pytestmark = pytest.mark.unit

# planner.recording.rerun_log: the recorder's own module (45 ms), for runs that record;
# pymap3d (20 ms) for geodetic conversions; concurrent.futures (the sweep's process pool,
# 20 ms with multiprocessing) for compare.
HEAVY = ("matplotlib", "pymavlink", "mavsdk", "rerun", "dask", "distributed",
         "scipy", "rasterio", "shapely", "planner.recording.rerun_log", "pymap3d",
         "concurrent.futures")

PROBE = """
import sys
from planner.cli import main
try:
    status = main(sys.argv[1:])
except SystemExit as exc:
    status = exc.code
heavy = {heavy!r}
print("LOADED", sorted(m for m in heavy if m in sys.modules), "STATUS", status)
"""


def loaded(*argv):
    r = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *map(str, argv)],
                       capture_output=True, text=True, timeout=120)
    line = next(x for x in r.stdout.splitlines() if x.startswith("LOADED"))
    return r, eval(line.split("LOADED", 1)[1].split("STATUS")[0])


def test_table_matches_what_each_module_registers():
    for module in dict.fromkeys(m for m, _ in COMMANDS.values()):
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).add_parser(sub)
        registered = {a.dest: a.help for a in sub._choices_actions}
        assert registered == {n: h for n, (m, h) in COMMANDS.items() if m == module}
    sub = next(a for a in build_parser([], load_all=True)._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)


def test_help_loads_no_numpy_and_lists_every_command():
    r, heavy = loaded("--help")
    assert heavy == []
    for name, (_, help_) in COMMANDS.items():
        assert name in r.stdout and help_[:30] in r.stdout
    r = subprocess.run([sys.executable, "-c",
                        "import sys; from planner.cli import main\n"
                        "try: main(['--help'])\nexcept SystemExit: pass\n"
                        "print('numpy' in sys.modules)"],
                       capture_output=True, text=True, timeout=60)
    assert r.stdout.strip().splitlines()[-1] == "False"


def test_sim_loads_neither_plotting_nor_mavlink_nor_rerun_nor_scipy_nor_gis_nor_pools(small_config):
    r, heavy = loaded("sim", "--config", small_config)
    assert "STATUS 0" in r.stdout, r.stderr
    assert heavy == []


def test_a_command_still_gets_its_own_options(small_config):
    r, _ = loaded("compare", "--help")
    assert "--seeds" in r.stdout and "STATUS 0" in r.stdout
    r, _ = loaded("sim", "--config", small_config, "--bogus")
    assert "unrecognized arguments: --bogus" in r.stderr and "STATUS 2" in r.stdout


def test_run_starts_its_vehicles_before_loading_plotting_and_gis(tmp_path):
    # A run that stops before any vehicle starts (its scenario is missing) has loaded what
    # starting vehicles needs and not what writing the figures and GIS files needs.
    r, heavy = loaded("run", "--config", tmp_path / "missing.toml")
    assert "STATUS 2" in r.stdout, r.stdout + r.stderr
    assert not {"matplotlib", "rasterio", "shapely"} & set(heavy), heavy

"""npc bench: the README table writer and the benchmark registry."""

from __future__ import annotations

import pytest

from gateway.bench.cli import (
    README_END,
    README_START,
    _load,
    benchmarks,
    markdown_table,
    write_readme_table,
)
from gateway.errors import ConfigError


def test_every_registered_benchmark_has_the_module_api():
    names = list(benchmarks())
    assert names[0] == "machine"
    assert {"decode", "record", "replay", "plan", "tsc1", "pcc"} <= set(names)
    for name in names:
        module = _load(name)
        assert module is not None, f"benchmark {name} is registered but missing"
        assert callable(module.add_arguments) and callable(module.run)


def test_readme_table_replaces_only_the_marked_block(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\nbefore\n{README_START}\nold figures\n{README_END}\nafter\n")
    write_readme_table(str(readme), {"decode": {"frames_per_s": 123456.0, "source": "log"}})
    text = readme.read_text()
    assert "old figures" not in text and "before" in text and "after" in text
    assert "| decode | frames_per_s | 1.235e+05 |" in text and "| decode | source | log |" in text
    assert text.index(README_START) < text.index("| decode |") < text.index(README_END)


def test_readme_without_markers_is_a_clear_error(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# no markers\n")
    with pytest.raises(ConfigError, match="markers"):
        write_readme_table(str(readme), {})


def test_markdown_table_names_the_machine():
    assert markdown_table({}).startswith("Machine: ")


def test_machine_reference_names_the_cpu_and_measures_both_workloads(tmp_path):
    import argparse

    from gateway.bench.machine import cpu_model, run

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Example  CPU @ 2.00GHz\nflags\t: avx\n")
    assert cpu_model(info) == "Example CPU @ 2.00GHz"
    assert cpu_model(tmp_path / "absent")  # falls back to platform, never empty
    figures = run(argparse.Namespace(repeats=2))
    assert figures["matmul_gflops"] > 0.1 and figures["copy_gb_per_s"] > 0.01
    assert figures["cpus"] >= 1

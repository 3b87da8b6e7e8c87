"""The benchmark suite runs at its quick size and writes the documented JSON."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench.py"


@pytest.mark.slow
def test_bench_quick_writes_medians_device_and_threads(tmp_path):
    spec = importlib.util.spec_from_file_location("bench", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "bench.json"
    bench.main(["--quick", "--only", "a", "b", "d", "f", "--repeats", "2", "--threads", "1", "--json", str(out)])
    data = json.loads(out.read_text())
    assert data["machine"]["device"] == "cpu" and data["machine"]["threads"] == 1 and data["repeats"] == 2
    for name in ("a_exact_50x4", "a_exact_1e4x100", "b_monte_carlo", "d_double_slit"):
        assert len(data[name]["times_s"]) == 2 and data[name]["median_s"] > 0
        assert "meets_target" not in data[name]  # targets are for the full sizes
    assert data["b_monte_carlo"]["closed_loops"] == 200 * 50 * 4
    assert data["d_double_slit"]["rollouts"] == 2 * (1 << 17)
    assert data["b_monte_carlo"]["keep"] == "totals" and data["b_monte_carlo_stepped"]["keep"] == "costs"
    for trials in (2_000, 10_000):
        assert data[f"f_summary_{trials}"]["closed_loops_per_s"] > 0


@pytest.mark.slow
def test_engine_bench_quick_times_eager_and_compiled_on_a_plain_module(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_engines", SCRIPT.with_name("bench_engines.py"))
    bench = importlib.util.module_from_spec(spec)
    sys.modules["bench_engines"] = bench  # torch.compile looks the plain modules' classes up by module
    spec.loader.exec_module(bench)
    out = tmp_path / "engines.json"
    data = bench.main(["--quick", "--only", "pendulum", "--json", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(data))
    runs = data["runs"]["pendulum"]
    for engine in ("eager", "compiled"):
        assert runs[engine]["ms_per_iteration"] > 0 and runs[engine]["first_call_s"] > 0
    assert runs["compiled_speedup_over_eager"] > 0 and data["machine"]["threads"] == 1


@pytest.mark.slow
def test_scaling_quick_fits_an_exponent_per_workload(tmp_path):
    """Each point in its own process; time grows with the work (a positive exponent), and the
    streaming simulate's memory does not grow tenfold with tenfold trials."""
    import subprocess

    script = SCRIPT.with_name("scaling.py")
    subprocess.run([sys.executable, str(script), "--quick", "--out", str(tmp_path)], check=True, capture_output=True)
    data = json.loads((tmp_path / "scaling.json").read_text())
    assert set(data["points"]) == {"trials", "trials_summary", "beta", "horizon", "samples", "runner"}
    assert (tmp_path / "scaling.png").stat().st_size > 0
    for kind in ("trials", "trials_summary", "beta", "horizon", "samples"):
        rows = data["points"][kind]
        assert len(rows) == 2 and all(r["seconds"] > 0 for r in rows), kind
    assert data["exponents"]["trials"]["time"] > 0.3
    assert data["exponents"]["trials"]["memory"] < 0.9
    # --only remeasures the workloads it names and keeps the others' points
    kept = data["points"]["beta"]
    subprocess.run(
        [sys.executable, str(script), "--quick", "--only", "horizon", "--out", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    again = json.loads((tmp_path / "scaling.json").read_text())
    assert again["points"]["beta"] == kept and set(again["points"]) == set(data["points"])
    assert again["points"]["horizon"] != data["points"]["horizon"]

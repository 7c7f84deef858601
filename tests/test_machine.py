"""The bench names the machine it measured: the CPU model and the vector units of its flags."""

from pathlib import Path

from ballbeam_mjx.experiments import bench


def test_machine_names_the_cpu_and_its_vector_units():
    info = bench.machine()
    assert info["cpu_count"] >= 1
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    if not text:
        assert info["vector_units"] == []
        return
    flags = set(next(ln for ln in text.splitlines() if ln.startswith("flags")).split(":", 1)[1].split())
    assert info["vector_units"] == [u for u in bench.VECTOR_UNITS if u in flags]
    assert info["cpu_model"] and info["cpu_model"] in text
    mhz = [ln.split(":", 1)[1] for ln in text.splitlines() if ln.startswith("cpu MHz")]
    assert info["cpu_mhz"] == (float(mhz[0]) if mhz else None)

"""`pss demo` pins the numerics that differ between x86 machines before torch loads."""


def test_the_demo_pins_mkl_and_aten_before_torch_loads_and_never_overrides_a_choice():
    from pss.cli import PINNED_NUMERICS, pin_numerics

    assert pin_numerics({}, False, "x86_64") == PINNED_NUMERICS
    assert pin_numerics({"MKL_CBWR": "AVX512"}, False, "x86_64") == {"ATEN_CPU_CAPABILITY": "avx2"}
    assert pin_numerics({}, True, "x86_64") == {}  # torch already chose its kernels
    assert pin_numerics({}, False, "aarch64") == {}  # the pins are x86 ones


def test_pss_demo_sets_the_pins_in_its_own_process_before_torch_loads():
    import subprocess
    import sys

    code = (
        "import os, sys; from pss.cli import main; "
        "rc = main(['demo', '--budget', '0']); "  # refused at parse: the pins come before it
        "print(os.environ.get('MKL_CBWR'), os.environ.get('ATEN_CPU_CAPABILITY'), rc)"
    )
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith(("MKL_", "ATEN_"))}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    import platform

    want = (
        "COMPATIBLE avx2 2" if platform.machine().lower() in ("x86_64", "amd64") else "None None 2"
    )
    assert out.stdout.strip() == want, out.stderr

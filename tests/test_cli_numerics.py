"""`pss demo` pins the numerics that differ between x86 machines before torch loads."""


def test_the_demo_pins_mkl_and_aten_before_torch_loads_and_never_overrides_a_choice():
    from pss.cli import PINNED_NUMERICS, pin_numerics

    assert pin_numerics({}, False, "x86_64") == PINNED_NUMERICS
    assert pin_numerics({"MKL_CBWR": "AVX512"}, False, "x86_64") == {"ATEN_CPU_CAPABILITY": "avx2"}
    assert pin_numerics({}, True, "x86_64") == {}  # torch already chose its kernels
    assert pin_numerics({}, False, "aarch64") == {}  # the pins are x86 ones

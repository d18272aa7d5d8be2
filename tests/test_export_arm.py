"""Cortex-M4F cross build of the firmware (Debian gcc-arm-none-eabi); skipped without it.

Install: apt-get install -y gcc-arm-none-eabi (≈ 30 s with apt-get update). The build
is ``make -C codegen arm``; sizes come from arm-none-eabi-size, the stack from
-fstack-usage/-fcallgraph-info plus the prologues of the newlib/libgcc functions used.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from formlearn_sym.export.arm import APT_INSTALL, build_arm, toolchain_available
from formlearn_sym.export.codegen import generate

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    not toolchain_available(),
    reason=f"arm-none-eabi toolchain not installed ({APT_INSTALL})")


@pytest.fixture(scope="module")
def arm(tmp_path_factory, scaled):
    gen = tmp_path_factory.mktemp("generated")  # fresh: the current preset
    generate(scaled, gen, weights=REPO / "generated" / "weights.npz", source={"preset": "scaled"})
    return build_arm(gen, tmp_path_factory.mktemp("arm"))


def test_single_precision_uses_no_software_double(arm):
    assert arm["single"].soft_double == []
    # the double build runs on the single-precision FPU through libgcc's soft double
    assert "__aeabi_dmul" in arm["double"].soft_double


def test_sizes_and_stack_are_reported(arm):
    for prec, b in arm.items():
        assert b.object_size["data"] == 0 and b.object_size["bss"] == 0  # no static state
        for mode, im in b.images.items():
            assert im["text"] > 0 and im["stack"] >= im["stack_own"] > 0, (prec, mode)
            assert im["stack_path"][0].startswith(("fl_step", "fl32_step"))
    s, d = arm["single"].images["learning"], arm["double"].images["learning"]
    # single precision: about half the RAM (state and work arrays are floats)
    assert s["ram"] < 0.6 * d["ram"]
    # fits a small Cortex-M4F (e.g. 256 KB flash / 64 KB RAM) with room to spare
    assert s["flash"] < 64 * 1024 and s["ram"] + s["stack"] < 32 * 1024
    assert d["stack"] < 4096 and s["stack"] < 2048

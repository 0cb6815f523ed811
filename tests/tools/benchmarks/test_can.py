"""tools/benchmarks/can.py: the cycle case moves every frame and splits off the plant's share."""

import pytest

from hal.bus import SIM_INTERFACES
from tools.benchmarks import can as bench


@pytest.mark.parametrize("interface", SIM_INTERFACES)
def test_cycle_case_moves_every_frame_and_reports_the_plant_devices_share(interface):
    (fig,) = bench._cycle_case(20, interface).values()
    assert fig["frames"] == 54
    assert fig["rejected"] == 0  # every frame passed the receivers' checks
    # the plant devices' services are a real part of the cycle, never all of it
    assert 0.0 < fig["plant_devices_median_us"] < fig["median_us"]


def test_batch_case_times_the_kernel_and_its_reference_in_one_run():
    from hal.codec import load_protocol

    (fig,) = bench._batch_case(load_protocol(), 20).values()
    assert fig["median_us"] > 0 and fig["reference_median_us"] > 0
    assert fig["reference_ratio"] == fig["reference_median_us"] / fig["median_us"]

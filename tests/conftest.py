import os

import pytest

from planners.cases import benchmark_dir, list_cases

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def tpcap_files():
    return list_cases(benchmark_dir("tpcap"))


@pytest.fixture(scope="session")
def liom_files():
    return list_cases(benchmark_dir("liom115"))

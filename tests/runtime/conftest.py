import pytest

# the virtual-clock run at the level of its parts lives in the pytest plugin (ppcnet.testing),
# with the fixture users get; the tests here import it from this module as before
from ppcnet.testing import virtual_run

__all__ = ["virtual_run"]


@pytest.fixture(scope="session")
def paper_virtual(paper):
    return virtual_run(paper)

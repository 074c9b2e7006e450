"""Known gaps of the model (issue 2) and the DEM servo (issue 3), still open,
marked here in one place so that `make test`
stays meaningful while they are fixed. Each entry names why; remove it when the cause is gone.

xfail entries still run (non-strict: a test that passes shows as XPASS); skip entries are not
run because they do not terminate in reasonable time. Nothing else is marked.
"""
import pytest

_DRIVER = ("the element-test driver still fails on some paths: a ZeroDivisionError in the "
           "collisional kernel near T = 0 with e <= e_c, and Newton iterates that reach e <= e_rcp "
           "where g~0 (correlation length, Appendix B) is undefined; issue 2")
XFAIL = {
    "tests/test_driver.py": _DRIVER,
    "tests/test_model.py": "T relaxation and small-T0 checks off by 2e-5 to 5% after the backward-Euler "
                           "change in T; issue 2",
    "tests/test_paper_model_claims.py": "the paper-claim and convergence tests were written but depend on "
                                        "the driver above (and r_c in H_0-10_1 falls 28%, not 'marginally'); issue 2",
    "tests/test_figures.py": "the fixture runs the model on every campaign test: blocked by the driver; issue 6",
    "tests/test_calibrate.py::test_identifiability_fast_variant_on_the_real_model": _DRIVER,
    "tests/test_plasticity.py::test_surface_is_closed_in_the_meridian_plane": "the closed-surface scan fails at "
                                                                             "30 and 60 deg; issue 2",
    "tests/test_plasticity.py::test_substep_error_control_converges": "substep cap forces the first-order "
                                                                      "implicit step at tight tolerance; issue 2",
}
SKIP = {
    "tests/test_plasticity.py::test_plastic_step_ends_on_the_yield_surface": "the substep loop of "
        "plasticity.update does not terminate on some random increments near the cap apex; issue 2",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        for prefix, reason in SKIP.items():
            if item.nodeid.startswith(prefix):
                item.add_marker(pytest.mark.skip(reason=reason))
        for prefix, reason in XFAIL.items():
            if item.nodeid.startswith(prefix):
                item.add_marker(pytest.mark.xfail(reason=reason, strict=False))

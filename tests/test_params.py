"""Parameters: the paper's defaults, TOML round trip, and bad input named precisely."""
import pytest

from constitutive.params import (
    Collisional,
    Micro,
    Params,
    ParamsError,
    QuasiStatic,
    load_params,
    params_to_dict,
    save_params,
)


def test_defaults_are_the_papers_tables(tmp_path):
    p = Params()
    assert (p.micro.rho_p, p.micro.d, p.micro.E_p, p.micro.mu_p, p.micro.eps_n) == (2600.0, 1e-3, 750e6, 0.35, 0.9)
    assert (p.collisional.e_cc, p.collisional.e_ce, p.collisional.e_m) == (0.69, 0.705, 1.5)  # ERRATA A1-A3
    qs = p.quasi_static
    assert (qs.E, qs.nu, qs.beta, qs.gamma, qs.delta_1, qs.delta_2) == (500e6, 0.3, 0.5, 3.185, 4.7, 0.8)
    assert (qs.theta_cc, qs.theta_ce, qs.theta_psi, qs.c_pc, qs.c_ppsi, qs.B_p, qs.xi_psi) == (
        0.145, 0.129, 0.5, 35.0, 640.0, 0.001, 3.4)


def test_toml_round_trip_and_atomic_write(tmp_path):
    p = Params(quasi_static=QuasiStatic(E=123e6))
    path = tmp_path / "p.toml"
    save_params(p, path, header="test set")
    assert load_params(path) == p
    assert path.read_text().startswith("# test set")
    assert [f.name for f in tmp_path.iterdir()] == ["p.toml"]  # no temporary left behind


def test_atomic_output_gives_the_usual_permissions_and_leaves_nothing_on_error(tmp_path):
    """atomic_output (the parameter files, the figures and REPORT.md): 0666 less the umask,
    not mkstemp's 0600 (which would leave the report's PNGs owner-only); a failing writer leaves
    no file and no temporary."""
    import os

    from constitutive.params import atomic_output
    umask = os.umask(0o022)
    try:
        atomic_output(tmp_path / "a.png", lambda fh: fh.write(b"png"))
        assert (tmp_path / "a.png").stat().st_mode & 0o777 == 0o644

        def broken(fh):
            fh.write(b"half")
            raise OSError("disk full")

        with pytest.raises(OSError):
            atomic_output(tmp_path / "b.png", broken)
    finally:
        os.umask(umask)
    assert [f.name for f in tmp_path.iterdir()] == ["a.png"]


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["quasi_static"].update(zeta=1.0), "unknown key(s) zeta"),
    (lambda d: d["quasi_static"].pop("gamma"), "missing key(s) gamma"),
    (lambda d: d["quasi_static"].update(nu=0.7), "quasi_static.nu = 0.7 is out of range"),
    (lambda d: d["micro"].update(eps_n="x"), "eps_n must be a number"),
    (lambda d: d.update(extra={}), "unknown table(s) extra"),
])
def test_bad_parameter_files_name_the_key(tmp_path, edit, message):
    import tomli_w
    d = params_to_dict(Params())
    edit(d)
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(d))
    with pytest.raises(ParamsError) as err:
        load_params(path)
    assert message in str(err.value) and str(path) in str(err.value)


def test_missing_file_and_invalid_values():
    with pytest.raises(ParamsError, match="no such parameter file"):
        load_params("/nonexistent/params.toml")
    with pytest.raises(ParamsError, match="gamma"):
        QuasiStatic(gamma=3.0)  # Eq. 36 needs gamma > 3
    with pytest.raises(ParamsError, match="e_cc"):
        Collisional(e_cc=0.5)  # below random close packing
    with pytest.raises(ParamsError, match="eps_n"):
        Micro(eps_n=1.0)

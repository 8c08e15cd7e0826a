"""Parameter sets: defaults, TOML round trip, refusal messages that name key and bound."""

import pytest

from holofc.params import Gains, ParamError, Params, load_params, params_to_toml


def write(tmp_path, text):
    p = tmp_path / "p.toml"
    p.write_text(text)
    return p


def test_defaults_are_the_papers_values():
    P = Params()
    assert P.vehicle.mass_kg == 1.32
    assert P.vehicle.I_B_diag_kg_m2 == (0.0154, 0.0154, 0.0263)
    assert P.vehicle.I_P_diag_kg_m2 == (8.45e-5, 8.45e-5, 4.58e-5)
    assert P.actuators.servo_delay_s == 0.018 and P.actuators.tilt_rate_max_rad_s == 4.1
    assert (P.rates.control_hz, P.rates.imu_hz, P.rates.mocap_hz, P.rates.tilt_link_hz) == (
        500.0, 250.0, 200.0, 55.0)
    assert P.gains.K_w3 == (6331.0, 6331.0, 6331.0)          # realistic preset flown
    from holofc.params import GAIN_PRESETS
    assert GAIN_PRESETS["ideal"].K_w3 == (3375.0, 3375.0, 3375.0)


def test_toml_round_trip(tmp_path):
    P = Params()
    assert load_params(write(tmp_path, params_to_toml(P))) == P


def test_shipped_default_file_loads():
    from pathlib import Path

    import holofc

    path = Path(holofc.__file__).parent / "data" / "default.toml"
    assert load_params(path) == Params()


@pytest.mark.parametrize("text,match", [
    ("[vehicle]\nmass_kgg = 1.0\n", r"vehicle\.mass_kgg: unknown key"),
    ("[vehicel]\n", r"unknown section \[vehicel\]"),
    ("[vehicle]\nmass_kg = 'heavy'\n", r"vehicle\.mass_kg: expected a number"),
    ("[vehicle]\nmass_kg = 50.0\n", r"vehicle\.mass_kg = 50\.0 kg is above its maximum 20\.0"),
    ("[actuators]\nservo_rate_hz = 0.0\n", r"actuators\.servo_rate_hz = 0\.0 Hz is below"),
    ("[rates]\nplant_substeps = 1.5\n", r"rates\.plant_substeps: expected an integer"),
    ("[controller]\nweighting = 'magic'\n", r"controller\.weighting: must be one of"),
    ("[aero]\nenabled = 'yes'\n", r"aero\.enabled: expected true/false"),
    ("[gains]\nK_p1 = [1.0, 2.0]\n", r"gains\.K_p1: expected a list of 3"),
    ("[gains]\nK_w3 = [1e6, 1e6, 1e6]\n", r"not Hurwitz"),
    ("[vehicle\n", r"not valid TOML"),
])
def test_bad_files_are_refused_with_the_key_named(tmp_path, text, match):
    with pytest.raises(ParamError, match=match):
        load_params(write(tmp_path, text))


def test_missing_file():
    with pytest.raises(ParamError, match="cannot read"):
        load_params("/nonexistent/holofc.toml")


def test_gains_are_immutable():
    g = Gains()
    with pytest.raises(AttributeError):
        g.k_H = 2.0  # type: ignore[misc]


# -- a partial [gains] / [nullspace] starts from the preset [controller] selects --------
# The paper's realistic gains (Sects. V-B, VI: triple poles at 10 and 18.5) and ideal
# ones (Sect. V-A1: poles at 9.5 and 15), written out here, not taken from GAIN_PRESETS.
REALISTIC = dict(K_p1=(30.0,) * 3, K_p2=(300.0,) * 3, K_p3=(1000.0,) * 3,
                 K_w1=(55.5,) * 3, K_w2=(1027.0,) * 3, K_w3=(6331.0,) * 3, k_H=1.0)
IDEAL = dict(K_p1=(28.5,) * 3, K_p2=(271.0,) * 3, K_p3=(857.0,) * 3,
             K_w1=(45.0,) * 3, K_w2=(675.0,) * 3, K_w3=(3375.0,) * 3, k_H=1.0)


def _changes(a, b):
    from holofc.daemon.replay import param_changes
    return param_changes(a, b)


def test_no_file_empty_file_and_defaults_named_are_one_set(tmp_path):
    from holofc.params import params_from_dict

    P = Params()
    assert P.gains == Gains(**REALISTIC)
    assert load_params(write(tmp_path, "")) == P
    assert params_from_dict({}) == P
    named = ('[gains]\nk_H = 1.0\nK_w3 = [6331.0, 6331.0, 6331.0]\n'
             '[nullspace]\nk_h2 = 5.0\n'
             '[controller]\ngains_preset = "realistic"\nweighting = "w_rest"\n'
             '[vehicle]\nmass_kg = 1.32\n')
    assert load_params(write(tmp_path, named)) == P
    assert load_params(write(tmp_path, "[gains]\n[nullspace]\n")) == P


def test_every_key_named_alone_at_its_default_gives_the_defaults():
    from holofc.params import describe, params_from_dict

    P = Params()
    for row in describe(P):
        sec, name = row["key"].split(".")
        assert params_from_dict({sec: {name: row["value"]}}) == P, row["key"]


def test_partial_gains_change_only_the_keys_they_name(tmp_path):
    P = load_params(write(tmp_path, "[gains]\nk_H = 0.25\n"))
    assert P.gains == Gains(**{**REALISTIC, "k_H": 0.25})
    assert _changes(Params(), P) == {"gains.k_H": 0.25}
    P = load_params(write(tmp_path, "[gains]\nK_p1 = [31.0, 30.0, 30.0]\n"))
    assert _changes(Params(), P) == {"gains.K_p1": [31.0, 30.0, 30.0]}


@pytest.mark.parametrize("order", ["controller first", "gains first"])
def test_partial_gains_start_from_the_files_preset(tmp_path, order):
    ctrl, gains = '[controller]\ngains_preset = "ideal"\n', "[gains]\nk_H = 0.25\n"
    text = ctrl + gains if order == "controller first" else gains + ctrl
    P = load_params(write(tmp_path, text))
    assert P.gains == Gains(**{**IDEAL, "k_H": 0.25})
    assert load_params(write(tmp_path, ctrl)).gains == Gains(**IDEAL)


def test_partial_nullspace_starts_from_the_weightings_preset(tmp_path):
    # unweighted law: k_h2 = 1, ratio 1 (docs/results.md, "Weights per law")
    P = load_params(write(tmp_path, '[nullspace]\nk_h2 = 2.0\n[controller]\n'
                                    'weighting = "unweighted"\n'))
    assert (P.nullspace.k_h2, P.nullspace.k_h1_ratio) == (2.0, 1.0)
    P = load_params(write(tmp_path, "[nullspace]\nk_h2 = 2.0\n"))
    assert (P.nullspace.k_h2, P.nullspace.k_h1_ratio) == (2.0, 0.1)


def test_partial_gains_are_checked_as_a_whole(tmp_path):
    # 30 * 300 = 9000 < 1e4 with the realistic K_p1, K_p2 the file leaves out
    with pytest.raises(ParamError, match=r"9000 vs 10000"):
        load_params(write(tmp_path, "[gains]\nK_p3 = [1e4, 1e4, 1e4]\n"))
    with pytest.raises(ParamError, match=r"gains\.k_Hx: unknown key"):
        load_params(write(tmp_path, "[gains]\nk_Hx = 1.0\n"))


def test_shipped_default_file_is_what_param_defaults_writes():
    """default.toml (installed as /etc/holofc/params.toml) carries the current docs."""
    from pathlib import Path

    import holofc

    path = Path(holofc.__file__).parent / "data" / "default.toml"
    assert path.read_text() == params_to_toml(Params())

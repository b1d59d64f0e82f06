import numpy as np
import pytest

from common.terms import Model, parse_spec, register, available_terms, Term


def test_base_model_prints_as_an_equation_with_units():
    m = Model(["mass", "damping", "stiffness"])
    assert m.equation([0.41, 5.2, 498]) == "f = 0.410 kg·ẍ + 5.20 N·s/m·ẋ + 498 N/m·x"


def test_regressor_columns_follow_eq3():
    m = Model(["mass", "damping", "stiffness"])
    x, xd, xdd = np.array([0.01, 0.02]), np.array([0.1, -0.2]), np.array([1.0, 2.0])
    phi = m.regressors(x, xd, xdd)
    assert phi.tolist() == [[1.0, 0.1, 0.01], [2.0, -0.2, 0.02]]
    np.testing.assert_allclose(m.force([0.4, 5, 500], x, xd, xdd), 0.4 * xdd + 5 * xd + 500 * x)


def test_scalar_row_equals_the_array_regressors_for_every_builtin_term():
    rng = np.random.default_rng(0)
    for name in available_terms():
        t = parse_spec(name)
        x, xd, xdd = rng.uniform(0.001, 0.03), rng.uniform(-0.1, 0.1), rng.uniform(-2, 2)
        np.testing.assert_allclose(t.scalar(x, xd, xdd), t.columns([x], [xd], [xdd])[0], rtol=1e-12)


def test_hunt_crossley_spec_carries_its_exponent():
    t = parse_spec("hunt_crossley(n=2)")
    assert t.params == ("hc_k", "hc_lambda")
    np.testing.assert_allclose(t.columns([0.01], [0.1], [0.0]), [[1e-4, 1e-5]])
    assert t.spec == "hunt_crossley(n=2)"


@pytest.mark.parametrize("spec,msg", [
    ("nonsense", "unknown term"),
    ("hunt_crossley(n=abc)", "must be a number"),
    ("hunt_crossley(n=9)", "n must be in"),
    ("mass(", "bad term spec"),
])
def test_bad_specs_are_refused_with_a_line_naming_them(spec, msg):
    with pytest.raises(ValueError, match=msg):
        parse_spec(spec)


def test_negative_stiffness_or_damping_is_implausible():
    m = Model(["mass", "damping", "stiffness"])
    assert m.implausible([0.4, -1.0, 500]) == ["damping"]
    assert m.implausible([0.4, 5.0, -3]) == ["stiffness"]
    assert m.implausible([0.4, 5.0, 500]) == []


def test_a_user_term_is_used_like_a_builtin():
    @register("test_user_term")
    def _t():
        return Term(name="test_user_term", params=("u",), units=("N/m²",), symbols=("x²",), meaning="test",
                    regressor=lambda x, xd, xdd: x * x, scalar=lambda x, xd, xdd: (x * x,), bounds=((0, np.inf),))

    m = Model(["stiffness", "test_user_term"])
    assert m.row(2.0, 0.0, 0.0) == [2.0, 4.0]
    assert "u N/m²" not in m.equation([1, 2]) and "N/m²·x²" in m.equation([1, 2])


def test_split_scalar_separates_inertia_from_the_rest():
    m = Model(["mass", "damping", "stiffness", "coulomb"])
    mass, f = m.split_scalar([0.4, 5.0, 500.0, 1.0], 0.01, 0.1)
    assert mass == 0.4
    assert f == pytest.approx(5.0 * 0.1 + 500 * 0.01 + np.tanh(0.1 / 0.002))

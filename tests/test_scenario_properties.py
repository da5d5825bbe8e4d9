"""Property tests of the scenario loader: any document gives a valid scenario or one clear ScenarioError."""

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from evesc.cosim.scenario import SECTIONS, Scenario, ScenarioError, from_document, load, section_fields
from evesc.physics.parameters import DriverParams

DRIVER_DEFAULTS = DriverParams().as_dict()
KEYS = {section: sorted(section_fields(section)) for section in SECTIONS}
VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                   st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                   st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))


@st.composite
def documents(draw):
    doc = {}
    for section in draw(st.lists(st.sampled_from([*SECTIONS, "bogus"]), max_size=4, unique=True)):
        known = KEYS.get(section, ["x"])
        keys = draw(st.lists(st.one_of(st.sampled_from(known), st.text(min_size=1, max_size=8)), max_size=5))
        doc[section] = {k: draw(VALUES) for k in keys}
    for key in draw(st.lists(st.sampled_from(["name", "description", "duration", "extra"]), max_size=3)):
        doc[key] = draw(VALUES)
    if draw(st.booleans()):
        doc[draw(st.sampled_from(list(SECTIONS)))] = draw(VALUES)   # a section that is not a table
    return doc


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(documents())
@example({"duration": 3, "road": {"surface": "ice", "mu": 0.2}, "vehicle": {"mass": 1500},
          "driver": {"speed_kmh": 80, "maneuver": "constant"}, "esc": {"enabled": False}})   # derived values
@example({"road": {"mu": 0.5}, "driver": {"amplitude_deg": 270}})
def test_any_document_is_a_scenario_or_a_scenario_error(doc):
    try:
        scn = from_document(doc, "prop.toml")
    except ScenarioError as exc:
        message = str(exc)
        assert message.startswith("prop.toml") and "\n" not in message
    else:
        assert isinstance(scn, Scenario)
        # Resolved means complete: the scenario's own parameters (and the document it came from) load back
        # to the same scenario, with every derived value (sliding friction, the ECU's estimate) kept.
        assert from_document(scn.parameters(), "prop.toml") == scn
        assert from_document(scn.document, "prop.toml") == scn
        assert scn.document == doc


@settings(max_examples=200, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
          deadline=None)
@given(st.text(max_size=200))
def test_any_text_file_is_a_scenario_or_a_scenario_error(tmp_path, text):
    path = tmp_path / "any.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load(path)
    except ScenarioError as exc:
        assert str(exc).startswith(str(path))


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(sorted(KEYS["driver"])), VALUES)
def test_overrides_are_checked_like_the_file(key, value):
    try:
        scn = Scenario().with_overrides({f"driver.{key}": value})
    except ScenarioError as exc:
        assert f"driver.{key}" in str(exc)
    else:
        assert getattr(scn.driver, key) == value or isinstance(value, int)
        stored = getattr(scn.driver, key)
        if isinstance(value, int) and not isinstance(value, bool) and isinstance(DRIVER_DEFAULTS[key], float):
            assert type(stored) is float and stored == float(value)   # a TOML integer where a float is expected
        else:
            assert type(stored) is type(value) and stored == value

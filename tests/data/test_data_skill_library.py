import json

import pytest

from kisa_lerobot.data.skill_library import Skill, SkillLibrary, SkillLibraryError


def _library() -> SkillLibrary:
    return SkillLibrary(
        (Skill("open_drawer", ("open the drawer", "pull the drawer open")), Skill("lift_block"))
    )


def test_names_texts_index_and_len():
    lib = _library()
    assert lib.names == ("open_drawer", "lift_block")
    # the first instruction stands for the skill; a skill without instructions uses its name
    assert lib.texts == ("open the drawer", "lift_block")
    assert lib.index("lift_block") == 1 and len(lib) == 2
    assert lib.index_of_text("pull the drawer open") == 0
    with pytest.raises(KeyError, match="open_drawer"):
        lib.index("close_drawer")


def test_save_load_round_trip_and_format(tmp_path):
    lib = _library()
    path = lib.save(tmp_path / "skills.json")
    assert json.loads(path.read_text()) == {
        "version": 1,
        "skills": [
            {"name": "open_drawer", "instructions": ["open the drawer", "pull the drawer open"]},
            {"name": "lift_block", "instructions": []},
        ],
    }
    back = SkillLibrary.load(path)
    assert back == lib and back.sha256() == lib.sha256()


def test_sha256_depends_on_content_and_order():
    lib = _library()
    assert len(lib.sha256()) == 64
    swapped = SkillLibrary(tuple(reversed(lib.skills)))
    renamed = SkillLibrary((Skill("open_drawer", ("open the drawer",)), Skill("lift_block")))
    assert len({lib.sha256(), swapped.sha256(), renamed.sha256()}) == 3


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"version": 1, "skills": []}, "empty"),
        ({"version": 1, "skills": [{"name": "a"}, {"name": "a"}]}, "Duplicate skill name 'a'"),
        ({"version": 1, "skills": [{"name": 3}]}, "must be a string"),
        ({"version": 1, "skills": [{"name": "a", "instructions": ["x", 5]}]}, "not a string"),
        ({"version": 1, "skills": [{"name": "a", "instructions": "x"}]}, "list of strings"),
        ({"version": 2, "skills": [{"name": "a"}]}, "version 2 is not supported"),
        ({"skills": [{"name": "a"}]}, 'no "version"'),
        ({"version": 1, "skills": ["a"]}, "bare string"),
        ({"version": 1, "skills": [{"name": "a", "text": "x"}]}, "unknown keys"),
        ({"version": 1, "skills": [{"name": " "}]}, "empty"),
        ([1, 2], "JSON object"),
    ],
)
def test_bad_libraries_raise_named_error(tmp_path, doc, match):
    with pytest.raises(SkillLibraryError, match=match):
        SkillLibrary.from_dict(doc)
    path = tmp_path / "lib.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(SkillLibraryError, match=str(path)):
        SkillLibrary.load(path)


def test_malformed_json_and_missing_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"version": 1, "skills": [')
    with pytest.raises(SkillLibraryError, match="not valid JSON"):
        SkillLibrary.load(path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        SkillLibrary.load(tmp_path / "missing.json")

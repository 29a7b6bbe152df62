

def test_study_dir_prefers_the_books_scale_and_ignores_the_others(tmp_path):
    from sspe.viz.results import study_dir

    assert study_dir(tmp_path, "head_design") is None
    for scale in ("fields-2", "tiny"):
        (tmp_path / "head_design" / scale).mkdir(parents=True)
    assert study_dir(tmp_path, "head_design") == tmp_path / "head_design" / "tiny"  # not a sweep's folder
    (tmp_path / "head_design" / "cpu").mkdir()
    assert study_dir(tmp_path, "head_design") == tmp_path / "head_design" / "cpu"

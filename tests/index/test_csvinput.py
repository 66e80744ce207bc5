"""GPS and tags CSVs as text: rows, file-and-line problems, conflicts (no store)."""

import pytest

from index.csvinput import (
    CsvError,
    csv_path,
    decode_csv,
    parse_gps_csv,
    parse_tags,
    parse_tags_csv,
    read_gps_csv,
    resolve_gps_images,
    resolve_gps_rows,
    tags_by_image,
)


def test_csv_path_is_spelled_like_images_path():
    assert csv_path(" ./././a\\b.jpg ") == "a/b.jpg"
    assert csv_path(None) == "" and csv_path("x/./y.jpg") == "x/./y.jpg"


def test_gps_rows_and_problems_with_lines():
    text = ("File , LAT_DEG,lon_deg\n"
            "./a.jpg,48.85,2.29\n"
            ",1,1\n"
            "b.jpg,91,0\n"
            "c.jpg,nan,3\n"
            "d.jpg,0,0\n"
            "e\\f.jpg,-33.9,151.2\n"
            "g.jpg,north,3\n")
    rows, problems = parse_gps_csv(text, "g.csv")
    assert rows == [("a.jpg", 48.85, 2.29, 2), ("e/f.jpg", -33.9, 151.2, 7)]
    assert problems[0] == "g.csv, line 3: empty path"
    assert problems[1].startswith("g.csv, line 4: invalid coordinates ('91', '0') for b.jpg")
    assert problems[2].startswith("g.csv, line 5: invalid coordinates")
    assert problems[3].startswith("g.csv, line 6: invalid coordinates (0, 0) for d.jpg")
    assert problems[4].startswith("g.csv, line 8: ") and len(problems) == 5


def test_gps_csv_that_cannot_be_read_names_file_and_line():
    with pytest.raises(CsvError, match=r"^g.csv, line 1: the GPS CSV lacks column lon_deg \(it has path, lat_deg\)"):
        parse_gps_csv("path,lat_deg\na.jpg,1\n", "g.csv")
    with pytest.raises(CsvError, match=r"^g.csv, line 1: the GPS CSV is empty"):
        parse_gps_csv("", "g.csv")
    with pytest.raises(CsvError, match=r"^g.csv, line 3: not a valid CSV: field larger than field limit"):
        parse_gps_csv("path,lat_deg,lon_deg\na.jpg,1,2\n" + "x" * 200_000 + ",1,2\n", "g.csv")


def test_decode_csv_refuses_utf16_and_latin1_with_the_line():
    assert decode_csv("\ufeffpath,tags\n".encode(), "t.csv", "tags CSV") == "path,tags\n"
    with pytest.raises(CsvError, match="UTF-16"):
        decode_csv("path\n".encode("utf-16"), "t.csv", "tags CSV")
    with pytest.raises(CsvError, match=r"^t.csv, line 3: the tags CSV is not UTF-8 text \(byte 0xe9\)"):
        decode_csv("path,tags\na.jpg,x\nb.jpg,café\n".encode("latin-1"), "t.csv", "tags CSV")


def test_read_gps_csv_of_a_missing_file(tmp_path):
    with pytest.raises(CsvError, match="cannot read the GPS CSV"):
        read_gps_csv(tmp_path / "none.csv")


def test_last_row_wins_and_conflicts_name_every_line():
    rows = [("a.jpg", 1.0, 2.0, 2), ("b.jpg", 5.0, 5.0, 3), ("a.jpg", 1.5, 2.0, 4), ("b.jpg", 5.0, 5.0, 5),
            ("a.jpg", 1.7, 2.0, 6)]
    last, conflicts = resolve_gps_rows(rows, "g.csv")
    assert last == [("a.jpg", 1.7, 2.0, 6), ("b.jpg", 5.0, 5.0, 5)]
    # b.jpg twice with one position is no conflict
    assert conflicts == ["g.csv: conflicting positions for a.jpg on lines 2, 4, 6; the last (line 6) is used"]


def test_identical_files_resolve_by_line_and_unmatched_by_line():
    last = [("z.jpg", 1.0, 1.0, 9), ("copy.jpg", 2.0, 2.0, 3), ("gone.jpg", 3.0, 3.0, 7),
            ("lost.jpg", 3.0, 3.0, 2), ("x.jpg", 4.0, 4.0, 5), ("x2.jpg", 4.0, 4.0, 6)]
    ids = {"z.jpg": 11, "copy.jpg": 11, "x.jpg": 5, "x2.jpg": 5}
    pos, conflicts, unmatched = resolve_gps_images(last, ids, "g.csv")
    assert pos == {5: (4.0, 4.0), 11: (1.0, 1.0)}  # line 9 is later than line 3
    assert conflicts == ["g.csv: conflicting positions for one photo (copy.jpg, z.jpg: identical files) "
                         "on lines 3, 9; the last (line 9) is used"]
    assert unmatched == [("lost.jpg", 2), ("gone.jpg", 7)]


def test_tags_cells_and_csv():
    assert parse_tags(' Eiffel  #Paris,paris;"night" ') == ["eiffel", "paris", "night"]
    assert parse_tags("") == [] and parse_tags(None) == []
    rows, problems = parse_tags_csv("PATH,Tags,other\n./a.jpg,x y\n,z\nb.jpg,\n", "t.csv")
    assert rows == [("a.jpg", ["x", "y"]), ("b.jpg", [])]
    assert problems == ["t.csv, line 3: empty path"]
    with pytest.raises(CsvError, match=r"^t.csv, line 1: a tags CSV needs columns path \(or file\) and tags; "
                                       r"it has path, label"):
        parse_tags_csv("path,label\na.jpg,x\n", "t.csv")


def test_tags_of_identical_files_are_united():
    rows = [("a.jpg", ["paris", "tower"]), ("gone.jpg", ["x"]), ("a_copy.jpg", ["night", "paris"]),
            ("c.jpg", [])]
    tagged, unmatched = tags_by_image(rows, {"a.jpg": 1, "a_copy.jpg": 1, "c.jpg": 3})
    assert tagged == {1: ["paris", "tower", "night"], 3: []}
    assert unmatched == ["gone.jpg"]


def test_tags_csv_error_names_the_line_that_failed():
    with pytest.raises(CsvError, match=r"^t.csv, line 4: not a valid CSV"):
        parse_tags_csv("path,tags\na.jpg,x\nb.jpg,y\n" + "z" * 200_000 + ",w\n", "t.csv")

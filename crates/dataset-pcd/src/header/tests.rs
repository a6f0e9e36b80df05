//! Header parsing: layout and errors naming the line.

use super::*;

const HEAD: &str = "# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS intensity t x ring y z pad
SIZE 1 8 4 2 4 4 2
TYPE U F F U F F I
COUNT 1 1 1 1 1 1 3
WIDTH 2
HEIGHT 3
VIEWPOINT 0 0 0 1 0 0 0
POINTS 6
DATA binary
";

#[test]
fn lays_out_fields() {
    let h = parse_header(HEAD.as_bytes()).expect("valid");
    assert_eq!(h.points, 6);
    assert_eq!(h.data, DataKind::Binary);
    assert_eq!(h.point_size, 1 + 8 + 4 + 2 + 4 + 4 + 6);
    assert_eq!(h.data_size, 6 * 29);
    assert_eq!(h.data_offset, HEAD.len());
    assert_eq!(h.data_line, 11);
    let roles: Vec<Role> = h.fields.iter().map(|f| f.role).collect();
    use Role::*;
    assert_eq!(roles, [Intensity, Time, X, Ring, Y, Z, Skip]);
    let offsets: Vec<usize> = h.fields.iter().map(|f| f.offset).collect();
    assert_eq!(offsets, [0, 1, 9, 13, 15, 19, 23]);
    assert_eq!(h.fields[6].count, 3);
    assert_eq!(h.fields[6].kind, Kind::Int);
}

#[test]
fn count_and_viewpoint_are_optional() {
    let text = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n";
    let h = parse_header(text.as_bytes()).expect("valid");
    assert_eq!(h.point_size, 12);
    assert_eq!(h.viewpoint, [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
    assert_eq!(h.data, DataKind::Ascii);
}

fn err_of(text: &str) -> PcdError {
    parse_header(text.as_bytes()).expect_err("invalid header")
}

#[test]
fn errors_name_the_line() {
    let e = err_of(&HEAD.replace("POINTS 6", "POINTS 7"));
    assert!(
        matches!(
            e,
            PcdError::PointsMismatch {
                line: 10,
                points: 7,
                width: 2,
                height: 3
            }
        ),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("DATA binary", "DATA zip"));
    assert!(
        matches!(e, PcdError::UnknownDataKind { line: 11, ref kind } if kind == "zip"),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("SIZE 1 8 4 2 4 4 2", "SIZE 1 8 4 2 4 4"));
    assert!(
        matches!(
            e,
            PcdError::LengthMismatch {
                line: 4,
                key: "SIZE",
                found: 6,
                expected: 7
            }
        ),
        "{e:?}"
    );
    let e = err_of(
        &HEAD
            .replace("TYPE U F F", "TYPE U F U")
            .replace("SIZE 1 8 4 2", "SIZE 1 8 3 2"),
    );
    assert!(
        matches!(e, PcdError::BadTypeSize { line: 5, size: 3, .. }),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("SIZE 1 8", "SIZE 1 2"));
    assert!(
        matches!(e, PcdError::BadTypeSize { line: 5, ref field, size: 2, .. } if field == "t"),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("TYPE U F F", "TYPE U D F"));
    assert!(
        matches!(
            e,
            PcdError::BadValue {
                line: 5,
                key: "TYPE",
                ..
            }
        ),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("COUNT 1 1 1", "COUNT 1 1 2"));
    assert!(
        matches!(
            e,
            PcdError::FieldCount {
                line: 6,
                count: 2,
                ..
            }
        ),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("COUNT 1 1 1", "COUNT 1 1 0"));
    assert!(
        matches!(
            e,
            PcdError::BadValue {
                line: 6,
                key: "COUNT",
                ..
            }
        ),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace(" ring y", " time y"));
    assert!(
        matches!(e, PcdError::DuplicateField { line: 3, ref field } if field == "time"),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace(" y z pad", " y w pad"));
    assert!(
        matches!(e, PcdError::MissingField { line: 3, field: "z" }),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("VERSION 0.7", "VERSION 0.6"));
    assert!(matches!(e, PcdError::UnsupportedVersion { line: 2, .. }), "{e:?}");
    let e = err_of(&HEAD.replace("WIDTH 2", "WIDTH -2"));
    assert!(
        matches!(
            e,
            PcdError::BadValue {
                line: 7,
                key: "WIDTH",
                ..
            }
        ),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0 0 1 0 0"));
    assert!(
        matches!(
            e,
            PcdError::BadValue {
                line: 9,
                key: "VIEWPOINT",
                ..
            }
        ),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("HEIGHT 3\n", "HEIGHT 3\nHEIGHT 3\n"));
    assert!(
        matches!(
            e,
            PcdError::DuplicateKey {
                line: 9,
                key: "HEIGHT"
            }
        ),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("HEIGHT 3\n", ""));
    assert!(
        matches!(
            e,
            PcdError::MissingKey {
                line: 10,
                key: "HEIGHT"
            }
        ),
        "{e:?}"
    );
    let e = err_of(&HEAD.replace("HEIGHT 3", "COLOR red"));
    assert!(matches!(e, PcdError::UnknownKey { line: 8, .. }), "{e:?}");
    let e = err_of(&HEAD.replace("DATA binary\n", ""));
    assert!(matches!(e, PcdError::NoDataLine { line: 10 }), "{e:?}");
    let e = err_of(
        &HEAD
            .replace("SIZE 1 8 4 2 4 4 2", "SIZE 1 8 4 2 4 4 8")
            .replace("COUNT 1 1 1 1 1 1 3", "COUNT 1 1 1 1 1 1 18446744073709551615"),
    );
    assert!(matches!(e, PcdError::TooLarge { line: 11 }), "{e:?}");
    let mut bytes = HEAD.as_bytes().to_vec();
    bytes[3] = 0xff;
    assert!(matches!(
        parse_header(&bytes),
        Err(PcdError::HeaderNotText { line: 1 })
    ));
}

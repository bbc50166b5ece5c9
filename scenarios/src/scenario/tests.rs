//! Every error kind names file:line:column with a hint; valid files load.

use std::path::Path;

use super::*;

fn errors(text: &str) -> Vec<ScenarioError> {
    parse("s.toml", text, Path::new(".")).unwrap_err().0
}

fn one(text: &str) -> ScenarioError {
    let e = errors(text);
    assert_eq!(e.len(), 1, "{e:?}");
    e.into_iter().next().unwrap()
}

const BASE: &str = "name = \"t\"\n[drive]\ncycle = \"ece15\"\n";

#[test]
fn unknown_key_has_position_and_closest_key() {
    let e = one(&format!(
        "{BASE}[[check]]\nname = \"f\"\nkind = \"fuel_max\"\nmax_l_per_100kn = 3\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (7, 1), "{e}");
    assert!(e.message.contains("unknown key `max_l_per_100kn`"), "{e}");
    assert_eq!(e.hint, "did you mean `max_l_per_100km`?");
    assert!(e.to_string().starts_with("s.toml:7:1: unknown key"), "{e}");
}

#[test]
fn wrong_type_has_position() {
    let e = one("name = \"t\"\n[initial]\nsoc = \"high\"\n[drive]\ncycle = \"ece15\"\n");
    assert_eq!((e.pos.line, e.pos.column), (3, 7), "{e}");
    assert!(e.message.starts_with("wrong type"), "{e}");
    assert!(!e.hint.is_empty());
}

#[test]
fn unknown_dbc_names_have_position_and_hint() {
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"drop\"\nmessage = \"BMS_Limit\"\nat = 1\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (6, 11), "{e}");
    assert!(e.message.contains("unknown DBC message `BMS_Limit`"), "{e}");
    assert_eq!(e.hint, "did you mean `BMS_Limits`?");
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"signal_override\"\nsignal = \"BMS_Limits.DischargeCurentLimit\"\nvalue = 10\nat = 1\n"
    ));
    assert_eq!(e.pos.line, 6, "{e}");
    assert!(e.hint.contains("DischargeCurrentLimit"), "{e}");
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"silence\"\nnode = \"BMZ\"\nat = 1\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (6, 8), "{e}");
    assert_eq!(e.hint, "did you mean `BMS`?");
}

#[test]
fn window_ending_before_it_starts() {
    let e = one(&format!(
        "{BASE}[[fault]]\nkind = \"sensor_offset\"\nsensor = \"pack_current\"\nvalue = 5\nfrom = 10\nto = 4\n"
    ));
    assert_eq!((e.pos.line, e.pos.column), (9, 6), "{e}");
    assert!(
        e.message.contains("ends at 4 s, before it starts at 10 s"),
        "{e}"
    );
}

#[test]
fn ranges_kinds_and_keys_per_kind() {
    let e = errors(&format!(
        "{BASE}[[fault]]\nkind = \"drop\"\nmessage = \"BMS_Limits\"\nprobability = 1.5\ndlc = 3\n[[check]]\nname = \"x\"\nkind = \"speed_trase\"\n"
    ));
    assert_eq!(e.len(), 3, "{e:?}");
    assert_eq!(e[0].pos.line, 8);
    assert!(e[0].message.contains("does not take `dlc`"), "{}", e[0]);
    assert_eq!(e[1].pos.line, 7);
    assert!(e[1].message.contains("outside 0 ..= 1"), "{}", e[1]);
    assert_eq!(e[2].hint, "did you mean `speed_trace`?");
}

#[test]
fn bad_csv_line_names_the_csv_file() {
    let dir = std::env::temp_dir().join(format!("scn_csv_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("c.csv"), "time_s,speed_kmh\n0,0\n5,abc\n").unwrap();
    let e = parse("s.toml", "name = \"t\"\n[drive]\ncsv = \"c.csv\"\n", &dir)
        .unwrap_err()
        .0;
    assert_eq!(e.len(), 1);
    assert!(e[0].file.ends_with("c.csv"), "{}", e[0]);
    assert_eq!((e[0].pos.line, e[0].pos.column), (3, 3));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn library_files_load() {
    let lib = Path::new(env!("CARGO_MANIFEST_DIR")).join("library");
    let mut n = 0;
    for f in collect_files(&lib).unwrap() {
        load(&f).unwrap_or_else(|e| panic!("{e}"));
        n += 1;
    }
    assert_eq!(n, 12);
}

//! Error messages of parameter files: position, and unknown keys before missing ones.

use super::*;

/// The embedded hybrid file with `from` (which must occur once) replaced by `to`.
fn hybrid_with(from: &str, to: &str) -> String {
    assert_eq!(MINIBUS_HYBRID_TOML.matches(from).count(), 1, "{from}");
    MINIBUS_HYBRID_TOML.replace(from, to)
}

/// The 1-based line and column where `needle` (which must occur once) starts in `text`.
fn line_col(text: &str, needle: &str) -> (usize, usize) {
    assert_eq!(text.matches(needle).count(), 1, "{needle}");
    let at = text.find(needle).unwrap();
    let line = text[..at].matches('\n').count() + 1;
    let column = at - text[..at].rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}

#[test]
fn the_embedded_files_are_valid() {
    HybridParams::minibus();
    ConventionalParams::minibus();
}

#[test]
fn a_typo_that_replaces_a_required_key_is_reported_as_the_unknown_key() {
    let text = hybrid_with("mass_kg = 5000.0", "mass_kgs = 5000.0");
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "mass_kgs");
    assert!(matches!(e, ParamError::Unknown { .. }), "{e}");
    assert_eq!(
        e.to_string(),
        format!(
            "p.toml:{line}:{column}: unknown key `vehicle.mass_kgs` (did you mean `vehicle.mass_kg`?)"
        )
    );
    assert_eq!(e.pos(), Some(Pos { line, column }));
}

#[test]
fn a_typo_in_a_later_section_comes_before_a_missing_key_in_an_earlier_one() {
    // Reading stops at the missing vehicle key, before [engine] is read: the typo there is
    // still reported first, as the earlier-read error may be its consequence.
    let text = hybrid_with("mass_kg = 5000.0", "").replace("idle_speed_rpm =", "idle_sped_rpm =");
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "idle_sped_rpm");
    assert_eq!(
        e.to_string(),
        format!(
            "p.toml:{line}:{column}: unknown key `engine.idle_sped_rpm` (did you mean `engine.idle_speed_rpm`?)"
        )
    );
}

#[test]
fn a_misspelt_section_is_reported_as_unknown_with_the_section_it_resembles() {
    let text = hybrid_with("[battery]", "[batery]");
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "batery");
    assert!(matches!(e, ParamError::Unknown { .. }), "{e}");
    assert_eq!(
        e.to_string(),
        format!("p.toml:{line}:{column}: unknown key `batery` (did you mean section `[battery]`?)")
    );
}

#[test]
fn a_misspelt_section_in_a_conventional_file_is_reported_too() {
    let text = MINIBUS_CONVENTIONAL_TOML.replace("[vehicle]", "[vehicles]");
    let e = ConventionalParams::from_toml("c.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "vehicles");
    assert_eq!(
        e.to_string(),
        format!(
            "c.toml:{line}:{column}: unknown key `vehicles` (did you mean section `[vehicle]`?)"
        )
    );
}

#[test]
fn a_hybrid_section_in_a_conventional_file_is_unknown() {
    let text = format!("{MINIBUS_CONVENTIONAL_TOML}\n[motor]\npeak_power_w = 1.0\n");
    let e = ConventionalParams::from_toml("c.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "[motor]");
    let column = column + 1;
    assert_eq!(
        e.to_string(),
        format!(
            "c.toml:{line}:{column}: unknown key `motor` \
             (only the hybrid minibus reads it: is this a hybrid parameter file?)"
        )
    );
}

#[test]
fn a_conventional_file_read_as_a_hybrid_one_says_so() {
    let text = MINIBUS_CONVENTIONAL_TOML;
    let e = HybridParams::from_toml("c.toml", text).unwrap_err();
    let (line, column) = line_col(text, "input_inertia_kg_m2");
    assert_eq!(
        e.to_string(),
        format!(
            "c.toml:{line}:{column}: unknown key `gearbox.input_inertia_kg_m2` \
             (only the conventional minibus reads it: is this a conventional parameter file?)"
        )
    );
}

#[test]
fn an_extra_unknown_key_gets_its_position_and_did_you_mean() {
    let text = hybrid_with("mass_kg = 5000.0", "mass_kg = 5000.0\nmass_kgg = 1.0");
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "mass_kgg");
    assert_eq!(
        e.to_string(),
        format!(
            "p.toml:{line}:{column}: unknown key `vehicle.mass_kgg` (did you mean `vehicle.mass_kg`?)"
        )
    );
}

#[test]
fn an_out_of_range_value_gives_its_line_and_column() {
    let text = hybrid_with("mass_kg = 5000.0", "mass_kg = -5000");
    let e = HybridParams::from_toml("p_neg.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "-5000");
    assert_eq!((line, column), (6, 11));
    assert_eq!(
        e.to_string(),
        "p_neg.toml:6:11: key `vehicle.mass_kg` = -5000 is outside the allowed range 500 ..= 40000"
    );
}

#[test]
fn an_out_of_range_array_element_points_at_the_element() {
    let text = hybrid_with(
        "ratios = [1.26, 0.352, 0.26]",
        "ratios = [1.26, 99.0, 0.26]",
    );
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "99.0");
    assert_eq!(
        e.to_string(),
        format!(
            "p.toml:{line}:{column}: key `gearbox.ratios[1]` = 99 is outside the allowed range 0.05 ..= 20"
        )
    );
}

#[test]
fn a_wrong_type_gives_the_value_position() {
    let text = hybrid_with("mass_kg = 5000.0", "mass_kg = \"heavy\"");
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "\"heavy\"");
    assert_eq!(
        e.to_string(),
        format!("p.toml:{line}:{column}: key `vehicle.mass_kg` must be a number in 500 ..= 40000")
    );
}

#[test]
fn a_missing_key_points_at_its_section_header() {
    let text = hybrid_with("mass_kg = 5000.0", "");
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    let (line, column) = line_col(&text, "[vehicle]");
    let column = column + 1;
    assert_eq!(
        e.to_string(),
        format!(
            "p.toml:{line}:{column}: missing key `vehicle.mass_kg` (allowed range 500 ..= 40000)"
        )
    );
}

#[test]
fn a_missing_section_points_at_the_start_of_the_file() {
    let e = HybridParams::from_toml("p.toml", "").unwrap_err();
    assert_eq!(
        e.to_string(),
        "p.toml:1:1: missing key `vehicle.mass_kg` (allowed range 500 ..= 40000)"
    );
    let e = HybridParams::from_toml("p.toml", "\n[vehicle]\nmass_kg = 5000.0\n").unwrap_err();
    assert!(
        e.to_string()
            .starts_with("p.toml:2:2: missing key `vehicle.frontal_area_m2`"),
        "{e}"
    );
}

#[test]
fn a_syntax_error_gives_its_position() {
    let text = hybrid_with("mass_kg = 5000.0", "mass_kg = = 5000.0");
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    let (line, _) = line_col(&text, "mass_kg = =");
    assert!(matches!(e, ParamError::Syntax { .. }), "{e}");
    assert!(e.to_string().starts_with(&format!("p.toml:{line}:")), "{e}");
    assert!(!e.to_string().contains('\n'), "{e}");
}

#[test]
fn values_that_do_not_fit_together_name_the_file() {
    let text = hybrid_with("idle_speed_rpm = 850.0", "idle_speed_rpm = 400.0");
    let e = HybridParams::from_toml("p.toml", &text).unwrap_err();
    assert!(matches!(e, ParamError::Inconsistent { .. }), "{e}");
    assert!(e.to_string().starts_with("p.toml: "), "{e}");
}

#[test]
fn columns_count_characters() {
    assert_eq!(Pos::of("a\nµµx", 6), Pos { line: 2, column: 3 });
    // An offset inside a character is that character.
    assert_eq!(Pos::of("a\nµµx", 5), Pos { line: 2, column: 2 });
    assert_eq!(Pos::of("", 0), Pos::START);
}

#[test]
fn a_part_of_a_few_keys_is_the_hint_before_edit_distance() {
    let known: Vec<String> = ["gear", "vehicle_speed_kmh", "engine_speed_rpm"]
        .map(String::from)
        .to_vec();
    // By edit distance alone `speed` is nearest `gear` (and too far for a hint).
    assert_eq!(closest("speed", &known), Some("vehicle_speed_kmh"));
    assert_eq!(closest("gaer", &known), Some("gear"));
    // A part of more than five names is no hint.
    let many: Vec<&str> = vec!["a_1", "a_2", "a_3", "a_4", "a_5", "a_6"];
    assert_eq!(part_of_few("a_", &many), None);
    assert_eq!(part_of_few("a_", &many[..5]), Some("a_1"));
    assert_eq!(part_of_few("", &many), None);
}

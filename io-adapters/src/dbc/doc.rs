//! `docs/network.md`, generated from the DBC so the documentation never drifts from it.

use std::fmt::Write as _;

use super::{ByteOrder, Network};
use crate::bus::bits::worst_case_frame_bits;

/// The command that regenerates `docs/network.md`.
pub const REGENERATE: &str = "cargo run -p io-adapters --example network_doc > docs/network.md";

fn join(names: &[String]) -> String {
    if names.is_empty() {
        "-".to_string()
    } else {
        names.join(", ")
    }
}

/// Markdown description of `network`: bus, message table, and a signal table per message.
pub fn network_markdown(network: &Network) -> String {
    let mut out = String::new();
    let w = &mut out;
    let _ = writeln!(w, "# The minibus CAN network\n");
    let _ = writeln!(
        w,
        "Generated from `io-adapters/dbc/minibus.dbc`, the single source of truth; do not edit \
         by hand. Regenerate with `{REGENERATE}` (a test fails when this file is stale).\n"
    );
    let _ = writeln!(
        w,
        "- Bus: classic CAN, {} kbit/s, 11-bit identifiers, Intel (little-endian) signals.",
        network.bitrate_bps() / 1000
    );
    let _ = writeln!(w, "- Nodes: {}.", network.nodes().join(", "));
    let load_pct: f64 = network
        .messages()
        .iter()
        .filter_map(|m| {
            m.cycle_time_ms.map(|ms| {
                f64::from(worst_case_frame_bits(m.handle.extended, m.dlc())) * 1000.0
                    / f64::from(ms)
            })
        })
        .sum::<f64>()
        / f64::from(network.bitrate_bps())
        * 100.0;
    let _ = writeln!(
        w,
        "- Worst-case bus load of the cyclic messages (all stuff bits): {load_pct:.1} %."
    );
    let _ = writeln!(
        w,
        "- Protected messages carry `RollingCounter` (4 bits, +1 per transmission, 15 wraps to \
         0, in byte 6) and `Checksum` (byte 7): CRC-8 SAE J1850 (polynomial 0x1D, initial value \
         0xFF, final XOR 0xFF) over the identifier low byte, the identifier high byte and data \
         bytes 0..6 (`io_adapters::dbc::checksum`).\n"
    );

    let mut messages: Vec<_> = network.messages().iter().collect();
    messages.sort_by_key(|m| (m.handle.extended, m.id()));
    let _ = writeln!(w, "## Messages (by priority)\n");
    let _ = writeln!(
        w,
        "| ID | Name | Sender | Receivers | Cycle (ms) | DLC | Counter + checksum |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|");
    for m in &messages {
        let cycle = m
            .cycle_time_ms
            .map_or_else(|| "-".to_string(), |ms| ms.to_string());
        let _ = writeln!(
            w,
            "| 0x{:03X} | {} | {} | {} | {} | {} | {} |",
            m.id(),
            m.name,
            m.sender,
            join(&m.receivers()),
            cycle,
            m.dlc(),
            if m.protection.is_some() { "yes" } else { "no" }
        );
    }
    for m in &messages {
        let _ = writeln!(w, "\n## 0x{:03X} {}\n", m.id(), m.name);
        if !m.comment.is_empty() {
            let _ = writeln!(w, "{}\n", m.comment);
        }
        let _ = writeln!(
            w,
            "| Signal | Bits | Type | Factor | Offset | Range | Unit | Receivers | Values | Comment |"
        );
        let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|---|");
        for s in &m.signals {
            let bits = match s.byte_order {
                ByteOrder::Intel => format!(
                    "{}..{} ({})",
                    s.start_bit,
                    s.start_bit + s.bit_len - 1,
                    s.bit_len
                ),
                ByteOrder::Motorola => format!("msb {} ({}, Motorola)", s.start_bit, s.bit_len),
            };
            let values = if s.value_table.is_empty() {
                "-".to_string()
            } else {
                s.value_table
                    .iter()
                    .map(|v| format!("{} {}", v.raw, v.name))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let unit = if s.unit.is_empty() { "-" } else { &s.unit };
            let comment = if s.comment.is_empty() {
                "-"
            } else {
                &s.comment
            };
            let _ = writeln!(
                w,
                "| {} | {} | {} | {} | {} | {} .. {} | {} | {} | {} | {} |",
                s.name,
                bits,
                if s.signed { "signed" } else { "unsigned" },
                s.factor,
                s.offset,
                s.min_physical,
                s.max_physical,
                unit,
                join(&s.receivers),
                values,
                comment.replace('|', "\\|")
            );
        }
    }
    out
}

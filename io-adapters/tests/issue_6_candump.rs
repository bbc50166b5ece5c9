//! Issue 6: candump `-l` logs. A sample written exactly as can-utils writes it parses; what the
//! writer writes reads back identically; bad lines name their number and fault.

use io_adapters::candump::{CandumpError, CandumpReader, CandumpWriter, LogEntry, LogFrame};
use io_adapters::CanFrame;
use proptest::prelude::*;

/// As `candump -l vcan0` (can-utils 2023.03) wrote it: standard, extended, remote with and
/// without DLC, DLC 0, an error frame (CAN_ERR_CRTL, RX overflow) and a CAN FD frame with BRS.
const SAMPLE: &str = "\
(1609779922.655421) vcan0 123#DEADBEEF
(1609779922.655500) vcan0 1BADC0DE#0102030405060708
(1609779922.655600) vcan0 7FF#R
(1609779922.655700) vcan0 00000100#R4
(1609779922.655800) vcan0 000#
(1609779922.655900) vcan0 20000004#0001000000000000
(1609779922.656000) vcan0 123##1DEADBEEF0102
";

#[test]
fn parses_a_log_written_by_candump() {
    let entries: Vec<LogEntry> = CandumpReader::new(SAMPLE.as_bytes())
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(entries.len(), 7);
    assert!(entries.iter().all(|e| e.interface == "vcan0"));
    assert_eq!(entries[0].t_ns, 1_609_779_922_655_421_000);
    assert_eq!(
        entries[0].classic().unwrap(),
        CanFrame::standard(0x123, &[0xDE, 0xAD, 0xBE, 0xEF])
    );
    let e = entries[1].classic().unwrap();
    assert!(e.extended && e.id == 0x1BAD_C0DE && e.len == 8);
    let r = entries[2].classic().unwrap();
    assert!(r.rtr && r.id == 0x7FF && r.len == 0);
    let r = entries[3].classic().unwrap();
    assert!(r.rtr && r.extended && r.id == 0x100 && r.len == 4);
    assert_eq!(entries[4].classic().unwrap(), CanFrame::standard(0, &[]));
    let err = entries[5].classic().unwrap();
    assert!(err.error && err.id == 4 && err.data[1] == 1);
    assert!(matches!(
        entries[6].classic(),
        Err(CandumpError::FdUnsupported)
    ));

    // And written back byte for byte.
    let mut w = CandumpWriter::new(Vec::new());
    for e in &entries {
        w.write_entry(e).unwrap();
    }
    assert_eq!(String::from_utf8(w.into_inner()).unwrap(), SAMPLE);
}

#[test]
fn bad_lines_report_number_and_fault_and_reading_goes_on() {
    let log = "(1.000000) can0 123#00\n\n(2.000000) can0 12345#00\n(3.000000) can0 123#11\n";
    let got: Vec<_> = CandumpReader::new(log.as_bytes()).collect();
    assert_eq!(got.len(), 3);
    match &got[1] {
        Err(CandumpError::Parse { line: 3, what }) => assert!(what.contains("3 (standard)")),
        other => panic!("{other:?}"),
    }
    assert!(got[2].is_ok());
}

fn arb_frame() -> impl Strategy<Value = CanFrame> {
    (any::<u32>(), 0u8..4, 0u8..=8, any::<[u8; 8]>()).prop_map(|(id, kind, len, data)| {
        let mut f = CanFrame::standard(0, &data[..usize::from(len)]);
        match kind {
            0 => f.id = id & 0x7FF,
            1 => {
                f.id = id & 0x1FFF_FFFF;
                f.extended = true;
            }
            2 => {
                f.id = id & 0x7FF;
                f.rtr = true;
                f.data = [0; 8];
            }
            _ => {
                f.id = (id & 0x1FFF_FFFF).max(1);
                f.error = true;
            }
        }
        f
    })
}

proptest! {
    #[test]
    fn written_logs_read_back_identically(
        frames in proptest::collection::vec((arb_frame(), 0u64..4_000_000_000_000_000), 0..40)
    ) {
        let mut w = CandumpWriter::new(Vec::new());
        for (f, t_us) in &frames {
            w.write_frame(t_us * 1_000, "can0", &LogFrame::Classic(*f)).unwrap();
        }
        let text = w.into_inner();
        let back: Vec<LogEntry> = CandumpReader::new(&text[..]).collect::<Result<_, _>>().unwrap();
        prop_assert_eq!(back.len(), frames.len());
        for (e, (f, t_us)) in back.iter().zip(&frames) {
            prop_assert_eq!(e.classic().unwrap(), *f);
            prop_assert_eq!(e.t_ns, t_us * 1_000);
        }
    }
}

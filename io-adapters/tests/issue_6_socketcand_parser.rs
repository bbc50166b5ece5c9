//! Issue 6: the socketcand parser never panics and never holds more than its bound, whatever a
//! client sends: random bytes, and random mixes of valid and broken commands split at random.

use io_adapters::socketcand::protocol::{
    encode_send, parse_client_command, parse_server_message, ClientCommand, ElementParser,
    MAX_ELEMENT_LEN,
};
use io_adapters::CanFrame;
use proptest::prelude::*;

fn arb_command() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        Just(b"< open can0 >".to_vec()),
        Just(b"< rawmode >".to_vec()),
        Just(b"< bcmmode >".to_vec()),
        Just(b"< echo >".to_vec()),
        (0u32..0x800, 0u8..=8, any::<[u8; 8]>()).prop_map(|(id, len, d)| {
            let mut out = Vec::new();
            encode_send(&mut out, &CanFrame::standard(id, &d[..usize::from(len)]));
            out
        }),
        proptest::collection::vec(any::<u8>(), 0..600),
        proptest::collection::vec(
            prop_oneof![Just(b'<'), Just(b'>'), Just(b' '), Just(b'a')],
            0..400
        ),
    ]
}

proptest! {
    #[test]
    fn parser_survives_anything_within_its_bound(
        cmds in proptest::collection::vec(arb_command(), 0..30),
        cut in 1usize..64,
    ) {
        let stream: Vec<u8> = cmds.concat();
        let mut p = ElementParser::new();
        let mut sends = 0usize;
        for chunk in stream.chunks(cut) {
            p.feed(chunk, |el| {
                if let Ok(text) = el {
                    assert!(text.len() < MAX_ELEMENT_LEN);
                    if let Ok(ClientCommand::Send(f)) = parse_client_command(text) {
                        assert!(f.len <= 8);
                        sends += 1;
                    }
                    let _ = parse_server_message(text);
                }
            });
            prop_assert!(p.buffered_len() <= MAX_ELEMENT_LEN);
        }
        let _ = sends;
    }

    #[test]
    fn every_encoded_send_parses_back(id in 0u32..0x800, len in 0u8..=8, d in any::<[u8; 8]>()) {
        let f = CanFrame::standard(id, &d[..usize::from(len)]);
        let mut out = Vec::new();
        encode_send(&mut out, &f);
        let mut got = Vec::new();
        ElementParser::new().feed(&out, |el| got.push(el.map(|t| parse_client_command(t).map(|c| match c {
            ClientCommand::Send(f) => Some(f),
            _ => None,
        }))));
        prop_assert_eq!(got, vec![Ok(Ok(Some(f)))]);
    }
}

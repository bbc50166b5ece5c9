//! Any bytes a client sends, split at an input-chosen point, through the socketcand element
//! parser and both command parsers: no panic, the buffer stays within its bound, every `send`
//! parses to a frame of at most 8 bytes.
#![no_main]

use io_adapters::socketcand::protocol::{
    parse_client_command, parse_server_message, ClientCommand, ElementParser, MAX_ELEMENT_LEN,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let cut = usize::from(data.first().copied().unwrap_or(1)).max(1);
    let mut p = ElementParser::new();
    for chunk in data.chunks(cut) {
        p.feed(chunk, |el| {
            if let Ok(text) = el {
                assert!(text.len() < MAX_ELEMENT_LEN);
                if let Ok(ClientCommand::Send(f)) = parse_client_command(text) {
                    assert!(f.len <= 8);
                }
                let _ = parse_server_message(text);
            }
        });
        assert!(p.buffered_len() <= MAX_ELEMENT_LEN);
    }
});

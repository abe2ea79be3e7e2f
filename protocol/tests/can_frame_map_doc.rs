//! `deploy/can-frame-map.md` cannot drift from the codec: every worked
//! example it gives decodes (and re-encodes to the same bytes), and every
//! frame it says a receiver must reject is rejected.

use teleop_protocol::can::{CanMessage, RawFrame};

/// The candump frames (`ID#HEX`) in the table rows of `section`, which ends
/// at the next heading or the next paragraph that is not a table.
fn frames(doc: &str, section: &str) -> Vec<RawFrame> {
    let start = doc
        .find(section)
        .unwrap_or_else(|| panic!("no `{section}` in the frame map"));
    doc[start..]
        .lines()
        .skip(1)
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .filter_map(|l| l.strip_prefix("| `")?.split('`').next())
        .map(|f| {
            let (id, hex) = f.split_once('#').unwrap_or_else(|| panic!("`{f}` is not ID#DATA"));
            let data: Vec<u8> = (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
                .collect();
            RawFrame::new(u16::from_str_radix(id, 16).unwrap(), &data).unwrap()
        })
        .collect()
}

fn doc() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/can-frame-map.md")).unwrap()
}

#[test]
fn every_worked_example_decodes_to_its_own_bytes() {
    let examples = frames(&doc(), "## Worked examples");
    assert!(examples.len() >= 17, "{} examples", examples.len());
    for frame in examples {
        let message = CanMessage::decode(&frame).unwrap_or_else(|e| panic!("{frame}: {e}"));
        assert_eq!(message.encode(), frame, "{message:?}");
    }
}

#[test]
fn every_frame_to_reject_is_rejected() {
    let rejects = frames(&doc(), "Frames a receiver must reject");
    assert!(rejects.len() >= 7, "{} rejects", rejects.len());
    for frame in rejects {
        assert!(CanMessage::decode(&frame).is_err(), "{frame} decoded");
    }
}

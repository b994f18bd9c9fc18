//! Push-bytes / pull-frames framing of the Oculus TCP stream: 16-byte header with magic
//! 0x4F53, then `payloadSize` bytes. Resynchronises on the magic after garbage, bounds the
//! payload size, and never treats "need more bytes" as an error.
#![warn(missing_docs)]

use super::protocol::{FIRE_V1_LEN, HEADER_LEN, MAX_PAYLOAD, MessageHeader, OCULUS_ID, msg_id};
use thiserror::Error;

/// What the framer skipped on its way to the next message; the stream goes on after it.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum FramingError {
    /// Bytes that did not start with the Oculus magic.
    #[error("skipped {skipped} bytes of garbage at stream offset {offset} before the next 0x4f53 header")]
    Garbage {
        /// Stream offset of the first byte skipped.
        offset: u64,
        /// How many bytes.
        skipped: usize,
    },
    /// A header whose payload is larger than any Oculus message.
    #[error("header at stream offset {offset} declares a {size}-byte payload (limit {MAX_PAYLOAD}); skipped it")]
    Oversized {
        /// Stream offset of the header.
        offset: u64,
        /// The payload size it declared.
        size: u32,
    },
}

/// Splits a byte stream into whole Oculus messages.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
    /// Stream offset of `buf[0]`.
    offset: u64,
}

const MAGIC: [u8; 2] = OCULUS_ID.to_le_bytes();

impl Framer {
    /// A framer with nothing buffered.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes; the next pull returns the messages they complete.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes held that do not yet form a whole message.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    fn consume(&mut self, n: usize) {
        self.buf.drain(..n);
        self.offset += n as u64;
    }

    /// The next whole message, `Ok(None)` when more bytes are needed, or an error describing
    /// bytes that were dropped (call again: framing continues after them).
    pub fn next_frame(&mut self) -> Result<Option<Vec<u8>>, FramingError> {
        let start = self.buf.windows(2).position(|w| w == MAGIC);
        match start {
            Some(0) => {}
            Some(skip) => {
                let offset = self.offset;
                self.consume(skip);
                return Err(FramingError::Garbage { offset, skipped: skip });
            }
            None => {
                // Keep a trailing 0x53 that may be the first half of a magic.
                let keep = usize::from(self.buf.last() == Some(&MAGIC[0]));
                let skip = self.buf.len() - keep;
                if skip == 0 {
                    return Ok(None);
                }
                let offset = self.offset;
                self.consume(skip);
                return Err(FramingError::Garbage { offset, skipped: skip });
            }
        }
        if self.buf.len() < HEADER_LEN {
            return Ok(None);
        }
        let header = MessageHeader::decode(&self.buf[..HEADER_LEN]).expect("magic checked above");
        if header.payload_size > MAX_PAYLOAD {
            let offset = self.offset;
            // Drop the magic so the search resumes after this header.
            self.consume(2);
            return Err(FramingError::Oversized { offset, size: header.payload_size });
        }
        // Fires with payloadSize 0 (the Blueprint viewer never sets it; TW sends the first 53
        // bytes of a v2 struct) are 53-byte v1 fires.
        let len = if header.msg_id == msg_id::SIMPLE_FIRE && header.payload_size == 0 {
            FIRE_V1_LEN
        } else {
            header.message_len()
        };
        if self.buf.len() < len {
            return Ok(None);
        }
        let frame = self.buf[..len].to_vec();
        self.consume(len);
        Ok(Some(frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sonar::protocol::MessageHeader;

    fn dummy() -> Vec<u8> {
        let mut b = Vec::new();
        MessageHeader { msg_id: msg_id::DUMMY, ..Default::default() }.encode(&mut b);
        b
    }

    #[test]
    fn byte_by_byte_and_garbage() {
        let mut stream = vec![1, 2, 0x53, 9];
        stream.extend(dummy());
        stream.extend([0x53]);
        stream.extend(dummy());
        let mut f = Framer::new();
        let (mut frames, mut errors) = (0, 0);
        for b in stream {
            f.push(&[b]);
            loop {
                match f.next_frame() {
                    Ok(Some(fr)) => {
                        assert_eq!(fr.len(), 16);
                        frames += 1
                    }
                    Ok(None) => break,
                    Err(_) => errors += 1,
                }
            }
        }
        assert_eq!(frames, 2);
        assert!(errors >= 2);
        assert_eq!(f.pending(), 0);
    }

    #[test]
    fn viewer_style_fire_without_payload_size_frames_as_53_bytes() {
        use crate::sonar::protocol::{FireConfig, Layout, Message, SimpleFire};
        let mut fire = SimpleFire::new(FireConfig::default(), Layout::V1, 0).encode();
        fire[10..14].copy_from_slice(&0u32.to_le_bytes());
        let mut f = Framer::new();
        f.push(&fire);
        f.push(&dummy());
        let frame = f.next_frame().unwrap().unwrap();
        assert_eq!(frame.len(), 53);
        assert!(matches!(Message::decode(&frame), Ok(Message::SimpleFire(s)) if s.config.range == 30.0));
        assert_eq!(f.next_frame().unwrap().unwrap().len(), 16);
    }

    #[test]
    fn oversized_header_is_skipped() {
        let mut b = Vec::new();
        MessageHeader { payload_size: u32::MAX, ..Default::default() }.encode(&mut b);
        b.extend(dummy());
        let mut f = Framer::new();
        f.push(&b);
        assert!(matches!(f.next_frame(), Err(FramingError::Oversized { offset: 0, .. })));
        assert!(matches!(f.next_frame(), Err(FramingError::Garbage { .. })));
        assert_eq!(f.next_frame().unwrap().unwrap().len(), 16);
    }
}

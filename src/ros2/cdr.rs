//! CDR, little endian, as ROS 2 serializes messages (XCDR1, what rmw_zenoh and rosbag2 carry):
//! a 4-byte encapsulation header `00 01 00 00`, then each primitive aligned to its own size
//! counted from the end of that header; strings as a u32 length with the NUL, the bytes and the
//! NUL; sequences as a u32 count, then the elements.

/// The encapsulation header of little-endian plain CDR.
pub const HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Writes one CDR message.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    /// A message with its encapsulation header written.
    pub fn new() -> CdrWriter {
        let mut buf = Vec::with_capacity(256);
        buf.extend_from_slice(&HEADER);
        CdrWriter { buf }
    }

    fn align(&mut self, size: usize) {
        let at = self.buf.len() - HEADER.len();
        let pad = (size - at % size) % size;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// A `uint8` (or `byte`).
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A `bool`.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `uint32` (also a sequence's length).
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `string`.
    pub fn string(&mut self, v: &str) {
        self.u32(v.len() as u32 + 1);
        self.buf.extend_from_slice(v.as_bytes());
        self.buf.push(0);
    }

    /// A sequence's element count.
    pub fn len(&mut self, n: usize) {
        self.u32(n as u32);
    }

    /// A `uint8[]`.
    pub fn bytes(&mut self, v: &[u8]) {
        self.len(v.len());
        self.buf.extend_from_slice(v);
    }

    /// The message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// A CDR message that is not what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdrError {
    /// Not little-endian plain CDR.
    #[error("not a little-endian CDR message (encapsulation {0:02x?}, expected 00 01 00 00)")]
    Encapsulation(Vec<u8>),
    /// It ends before the message does.
    #[error("the message ends at byte {0}, in the middle of a field")]
    Short(usize),
    /// A string that is not UTF-8 or lacks its NUL.
    #[error("a string at byte {0} is not NUL-terminated UTF-8")]
    BadString(usize),
}

/// Reads one CDR message.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header.
    pub fn new(data: &'a [u8]) -> Result<CdrReader<'a>, CdrError> {
        match data.get(..4) {
            Some(h) if h[0] == 0 && h[1] == 1 => Ok(CdrReader { data, at: 4 }),
            _ => Err(CdrError::Encapsulation(
                data.iter().take(4).copied().collect(),
            )),
        }
    }

    fn take(&mut self, align: usize, n: usize) -> Result<&'a [u8], CdrError> {
        let offset = self.at - HEADER.len();
        self.at += (align - offset % align) % align;
        let bytes = self
            .data
            .get(self.at..self.at + n)
            .ok_or(CdrError::Short(self.data.len()))?;
        self.at += n;
        Ok(bytes)
    }

    /// A `uint8`.
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1, 1)?[0])
    }

    /// An `int32`.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.take(4, 4)?.try_into().expect("4")))
    }

    /// A `uint32`.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.take(4, 4)?.try_into().expect("4")))
    }

    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.take(8, 8)?.try_into().expect("8")))
    }

    /// A `string`.
    pub fn string(&mut self) -> Result<String, CdrError> {
        let n = self.u32()? as usize;
        let start = self.at;
        let bytes = self.take(1, n)?;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text)
                .map(str::to_string)
                .map_err(|_| CdrError::BadString(start)),
            _ => Err(CdrError::BadString(start)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_align_from_the_end_of_the_header() {
        // std_msgs/Header { stamp: {sec: 1, nanosec: 2}, frame_id: "world" }, then a float64.
        let mut w = CdrWriter::new();
        w.i32(1);
        w.u32(2);
        w.string("world");
        w.f64(1.5);
        let bytes = w.finish();
        let mut expected = vec![0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 6, 0, 0, 0];
        expected.extend_from_slice(b"world\0");
        expected.extend_from_slice(&[0; 6]); // 18 bytes in: padded to 24 for the float64
        expected.extend_from_slice(&1.5f64.to_le_bytes());
        assert_eq!(bytes, expected);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!((r.i32(), r.u32()), (Ok(1), Ok(2)));
        assert_eq!(r.string().as_deref(), Ok("world"));
        assert_eq!(r.f64(), Ok(1.5));
        assert_eq!(r.f64(), Err(CdrError::Short(bytes.len())));
    }

    #[test]
    fn a_message_in_another_encoding_is_refused() {
        assert!(matches!(
            CdrReader::new(&[0, 0, 0, 0, 1]),
            Err(CdrError::Encapsulation(_))
        ));
        assert!(CdrReader::new(&[0, 1]).is_err());
    }
}

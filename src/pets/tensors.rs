//! The file container of datasets and models: safetensors (f32 tensors, little-endian) with
//! skyhaul's own header as JSON in the `skyhaul` metadata entry. Python reads both with the
//! `safetensors` package (`safetensors.numpy.load_file`, and `safe_open(...).metadata()` for the
//! header). Files of the JSON formats used before are refused, naming their format.

use serde::de::DeserializeOwned;
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;

/// The metadata entry holding skyhaul's header.
pub const HEADER_KEY: &str = "skyhaul";

/// A tensor file that cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum TensorFileError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not what it should be (the message says what it is).
    #[error("{path}: {what}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        what: String,
    },
}

/// One named f32 tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Its shape, outermost first.
    pub shape: Vec<usize>,
    /// Its values, row-major.
    pub data: Vec<f32>,
}

/// Encodes `header` and `tensors` (name, shape, values) as a safetensors file's bytes.
pub fn encode<H: Serialize>(header: &H, tensors: &[(String, Vec<usize>, &[f32])]) -> Vec<u8> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(name, shape, data)| {
            assert_eq!(shape.iter().product::<usize>(), data.len(), "{name}: shape");
            (
                name.clone(),
                shape.clone(),
                data.iter().flat_map(|x| x.to_le_bytes()).collect(),
            )
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = bytes
        .iter()
        .map(|(name, shape, data)| {
            let view =
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), data)
                    .expect("the shape fits the data");
            (name.clone(), view)
        })
        .collect();
    let mut metadata = HashMap::new();
    metadata.insert(
        HEADER_KEY.to_string(),
        serde_json::to_string(header).expect("headers serialize"),
    );
    safetensors::serialize(views, Some(metadata)).expect("f32 tensors serialize")
}

/// Writes a file of [`encode`].
pub fn write<H: Serialize>(
    path: &Path,
    header: &H,
    tensors: &[(String, Vec<usize>, &[f32])],
) -> Result<(), TensorFileError> {
    std::fs::write(path, encode(header, tensors)).map_err(|source| TensorFileError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Decodes a file's bytes into its header and tensors; `origin` names it in errors, and
/// `expected` is the header's `format` that the caller reads.
pub fn decode<H: DeserializeOwned>(
    bytes: &[u8],
    origin: &str,
    expected: &str,
) -> Result<(H, HashMap<String, Tensor>), TensorFileError> {
    let format = |what: String| TensorFileError::Format {
        path: origin.to_string(),
        what,
    };
    if bytes.first() == Some(&b'{') {
        // skyhaul's JSON formats before safetensors begin with their header object.
        let name = old_format_name(bytes).unwrap_or_else(|| "JSON".into());
        return Err(format(format!(
            "a file in the old format `{name}` (JSON); this skyhaul reads `{expected}` \
             (safetensors): make it again with this version (`collect`, `train` or `learn`)"
        )));
    }
    let (_, metadata) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| format(format!("not a safetensors file ({e})")))?;
    let header_text = metadata
        .metadata()
        .as_ref()
        .and_then(|m| m.get(HEADER_KEY))
        .ok_or_else(|| {
            format(format!(
                "a safetensors file without a `{HEADER_KEY}` header"
            ))
        })?;
    let value: serde_json::Value = serde_json::from_str(header_text)
        .map_err(|e| format(format!("the `{HEADER_KEY}` header is not JSON ({e})")))?;
    match value.get("format").and_then(|f| f.as_str()) {
        Some(f) if f == expected => {}
        other => {
            return Err(format(format!(
                "format {}, expected {expected}",
                other.unwrap_or("(none)")
            )))
        }
    }
    let header: H = serde_json::from_value(value)
        .map_err(|e| format(format!("the `{HEADER_KEY}` header: {e}")))?;
    let file = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| format(format!("not a safetensors file ({e})")))?;
    let mut tensors = HashMap::new();
    for (name, view) in file.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(format(format!(
                "tensor {name} is {:?}, not F32",
                view.dtype()
            )));
        }
        let data = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        tensors.insert(
            name,
            Tensor {
                shape: view.shape().to_vec(),
                data,
            },
        );
    }
    Ok((header, tensors))
}

/// Reads a file of [`encode`].
pub fn read<H: DeserializeOwned>(
    path: &Path,
    expected: &str,
) -> Result<(H, HashMap<String, Tensor>), TensorFileError> {
    let bytes = std::fs::read(path).map_err(|source| TensorFileError::Io {
        path: path.display().to_string(),
        source,
    })?;
    decode(&bytes, &path.display().to_string(), expected)
}

/// Takes tensor `name` of `shape` out of `tensors`, or says which is missing or misshapen.
pub fn take(
    tensors: &mut HashMap<String, Tensor>,
    name: &str,
    shape: &[usize],
    origin: &str,
) -> Result<Vec<f32>, TensorFileError> {
    let t = tensors
        .remove(name)
        .ok_or_else(|| TensorFileError::Format {
            path: origin.to_string(),
            what: format!("tensor {name} is missing"),
        })?;
    if t.shape != shape {
        return Err(TensorFileError::Format {
            path: origin.to_string(),
            what: format!("tensor {name} has shape {:?}, expected {shape:?}", t.shape),
        });
    }
    Ok(t.data)
}

/// The `format` of an old JSON file's header (its first line), if it has one.
fn old_format_name(bytes: &[u8]) -> Option<String> {
    let head = &bytes[..bytes.len().min(4096)];
    let text = String::from_utf8_lossy(head);
    let at = text.find("\"format\"")?;
    let rest = &text[at + "\"format\"".len()..];
    let start = rest.find('"')? + 1;
    let end = rest[start..].find('"')?;
    Some(rest[start..start + end].to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    struct Header {
        format: String,
        rows: usize,
    }

    #[test]
    fn tensors_and_header_read_back_exactly() {
        let header = Header {
            format: "test-1".into(),
            rows: 2,
        };
        let values = [1.0f32, -0.0, f32::MIN_POSITIVE, 1.0e-42, 3.5, f32::MAX];
        let bytes = encode(&header, &[("x".into(), vec![2, 3], &values[..])]);
        let (h, mut t): (Header, _) = decode(&bytes, "mem", "test-1").unwrap();
        assert_eq!(h, header);
        let x = take(&mut t, "x", &[2, 3], "mem").unwrap();
        assert!(x
            .iter()
            .zip(&values)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        // Another format, a wrong shape and an old JSON file are clear errors.
        let e = decode::<Header>(&bytes, "mem", "test-2").unwrap_err();
        assert!(
            e.to_string().contains("format test-1, expected test-2"),
            "{e}"
        );
        let (_, mut t): (Header, _) = decode(&bytes, "mem", "test-1").unwrap();
        let e = take(&mut t, "x", &[3, 2], "mem").unwrap_err();
        assert!(e.to_string().contains("shape [2, 3]"), "{e}");
        let old = b"{\"format\":\"skyhaul-dataset-1\",\"rows\":3}\n\0\0\0\0";
        let e = decode::<Header>(old, "old.skyds", "test-1").unwrap_err();
        assert!(
            e.to_string().contains("old format `skyhaul-dataset-1`"),
            "{e}"
        );
    }
}

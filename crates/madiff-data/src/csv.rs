//! A small RFC 4180 CSV reader (quoted fields with `""` escapes and embedded commas, as EPIC's
//! `all_nouns` column `"['tap', 'water']"` needs), with columns looked up by header name.

use crate::error::{read_bytes, DataError};
use std::path::{Path, PathBuf};

/// A parsed CSV file.
#[derive(Debug, Clone)]
pub struct Table {
    /// The file it came from (for error messages).
    pub path: PathBuf,
    /// Column names, when the file has a header row.
    pub header: Option<Vec<String>>,
    /// Data rows with their 1-based line numbers.
    pub rows: Vec<(usize, Vec<String>)>,
}

impl Table {
    /// Parse `text` (from `path`); `has_header` says whether the first row names the columns.
    pub fn parse(path: &Path, text: &str, has_header: bool) -> Result<Self, DataError> {
        let mut rows = split_records(path, text)?;
        let header = if has_header {
            if rows.is_empty() {
                return Err(DataError::Csv {
                    path: path.into(),
                    line: 1,
                    msg: "empty file, header expected".into(),
                });
            }
            let (_, mut h) = rows.remove(0);
            if let Some(first) = h.first_mut() {
                *first = first.trim_start_matches('\u{feff}').to_owned();
            }
            Some(h.into_iter().map(|s| s.trim().to_owned()).collect())
        } else {
            None
        };
        Ok(Table { path: path.into(), header, rows })
    }

    /// Read and parse a file.
    pub fn read(path: &Path, has_header: bool) -> Result<Self, DataError> {
        let bytes = read_bytes(path)?;
        let text = String::from_utf8(bytes).map_err(|e| DataError::Csv {
            path: path.into(),
            line: 0,
            msg: format!("not UTF-8: {e}"),
        })?;
        Self::parse(path, &text, has_header)
    }

    /// Index of the column named `name`.
    pub fn column(&self, name: &str) -> Result<usize, DataError> {
        let h = self.header.as_ref().ok_or_else(|| DataError::Csv {
            path: self.path.clone(),
            line: 1,
            msg: format!("column `{name}` requested from a file without header"),
        })?;
        h.iter().position(|c| c == name).ok_or_else(|| DataError::Csv {
            path: self.path.clone(),
            line: 1,
            msg: format!("column `{name}` missing from the header"),
        })
    }

    /// Field `col` (named `name` for messages) of a row, trimmed.
    pub fn field<'a>(
        &self,
        row: &'a (usize, Vec<String>),
        col: usize,
        name: &str,
    ) -> Result<&'a str, DataError> {
        row.1.get(col).map(|s| s.trim()).ok_or_else(|| DataError::Csv {
            path: self.path.clone(),
            line: row.0,
            msg: format!("column `{name}` missing (row has {} fields)", row.1.len()),
        })
    }

    /// Field parsed as `T`.
    pub fn parse_field<T: std::str::FromStr>(
        &self,
        row: &(usize, Vec<String>),
        col: usize,
        name: &str,
    ) -> Result<T, DataError> {
        let s = self.field(row, col, name)?;
        s.parse().map_err(|_| DataError::Csv {
            path: self.path.clone(),
            line: row.0,
            msg: format!("column `{name}`: cannot parse `{s}`"),
        })
    }
}

/// Split text into records of fields. Blank lines are skipped.
fn split_records(path: &Path, text: &str) -> Result<Vec<(usize, Vec<String>)>, DataError> {
    let mut out = Vec::new();
    let mut fields = Vec::new();
    let mut field = String::new();
    let mut in_quotes = false;
    let mut line = 1;
    let mut record_line = 1;
    let mut was_quoted = false;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if in_quotes {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    field.push('"');
                }
                '"' => in_quotes = false,
                '\n' => {
                    line += 1;
                    field.push('\n');
                }
                _ => field.push(c),
            }
            continue;
        }
        match c {
            '"' if field.trim().is_empty() && !was_quoted => {
                field.clear();
                in_quotes = true;
                was_quoted = true;
            }
            '"' => {
                return Err(DataError::Csv {
                    path: path.into(),
                    line,
                    msg: "stray quote inside a field".into(),
                })
            }
            ',' => {
                fields.push(std::mem::take(&mut field));
                was_quoted = false;
            }
            '\r' => {}
            '\n' => {
                fields.push(std::mem::take(&mut field));
                was_quoted = false;
                if !(fields.len() == 1 && fields[0].trim().is_empty()) {
                    out.push((record_line, std::mem::take(&mut fields)));
                }
                fields.clear();
                line += 1;
                record_line = line;
            }
            _ => {
                if was_quoted && !c.is_whitespace() {
                    return Err(DataError::Csv {
                        path: path.into(),
                        line,
                        msg: "text after a closing quote".into(),
                    });
                }
                field.push(c)
            }
        }
    }
    if in_quotes {
        return Err(DataError::Csv {
            path: path.into(),
            line: record_line,
            msg: "unterminated quoted field".into(),
        });
    }
    if !field.is_empty() || !fields.is_empty() {
        fields.push(field);
        if !(fields.len() == 1 && fields[0].trim().is_empty()) {
            out.push((record_line, fields));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoted_fields_and_lines() {
        let t = Table::parse(
            Path::new("a.csv"),
            "id,nouns,n\r\nP01_01_0,\"['tap', 'water']\",3\n\nP01_01_1,\"say \"\"hi\"\"\",4",
            true,
        )
        .unwrap();
        assert_eq!(t.header.as_deref().unwrap(), ["id", "nouns", "n"]);
        assert_eq!(t.rows[0], (2, vec!["P01_01_0".into(), "['tap', 'water']".into(), "3".into()]));
        assert_eq!(t.rows[1].0, 4);
        assert_eq!(t.rows[1].1[1], "say \"hi\"");
        let c = t.column("n").unwrap();
        assert_eq!(t.parse_field::<u32>(&t.rows[1], c, "n").unwrap(), 4);
        assert!(t.column("verb").is_err());
    }

    #[test]
    fn malformed_rows_name_the_line() {
        let e = Table::parse(Path::new("b.csv"), "a,b\n1,\"open", true).unwrap_err();
        assert!(e.to_string().contains("b.csv: line 2"), "{e}");
        let t = Table::parse(Path::new("b.csv"), "a,b\n1\nx,y", true).unwrap();
        let e = t.field(&t.rows[0], 1, "b").unwrap_err();
        assert!(e.to_string().contains("line 2") && e.to_string().contains("`b`"), "{e}");
        let e = t.parse_field::<u32>(&t.rows[1], 0, "a").unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
    }
}

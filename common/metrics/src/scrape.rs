//! The client side of `/metrics`: a plain HTTP GET on loopback and reading one sample out of the
//! Prometheus/OpenMetrics text. Used by `pickfleet bench fleet` and the end-to-end tests.

use std::io::{Read, Write};
use std::time::Duration;

/// A plain HTTP/1.1 GET of an `http://host:port/path` URL; returns (status code, body).
pub fn http_get(url: &str) -> std::io::Result<(u16, String)> {
    let rest = url.strip_prefix("http://").ok_or_else(|| std::io::Error::other("http:// only"))?;
    let (host, path) =
        rest.split_once('/').map(|(h, p)| (h, format!("/{p}"))).unwrap_or((rest, "/".into()));
    let mut stream = std::net::TcpStream::connect(host)?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n")?;
    let mut response = String::new();
    stream.read_to_string(&mut response)?;
    let (head, body) = response.split_once("\r\n\r\n").unwrap_or((&response, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|code| code.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("bad HTTP response: {head}")))?;
    Ok((status, body.to_string()))
}

/// The value of an un-labelled sample `name` in Prometheus text, if present.
pub fn metric_value(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(name).and_then(|rest| rest.strip_prefix(' ')))
        .and_then(|v| v.trim().parse().ok())
}

/// Every sample of family `name` that has labels, as (label text inside the braces, value):
/// `pickfleet_eval_completion{split="test",objects="20"} 0.5` gives
/// (`split="test",objects="20"`, 0.5).
pub fn labelled_values(text: &str, name: &str) -> Vec<(String, f64)> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let rest = l.strip_prefix(name)?.strip_prefix('{')?;
            let (labels, value) = rest.split_once("} ")?;
            Some((labels.to_string(), value.trim().parse().ok()?))
        })
        .collect()
}

/// The value of label `key` in label text `split="test",objects="20"`.
pub fn label<'a>(labels: &'a str, key: &str) -> Option<&'a str> {
    labels.split(',').find_map(|kv| {
        let (k, v) = kv.split_once('=')?;
        (k == key).then(|| v.trim_matches('"'))
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn reads_the_named_unlabelled_sample_only() {
        let text = "# HELP a_total x\na_total_more 9\na_total 3\nb{l=\"x\"} 4\n";
        assert_eq!(super::metric_value(text, "a_total"), Some(3.0));
        assert_eq!(super::metric_value(text, "b"), None);
        assert_eq!(super::metric_value(text, "c"), None);
        let cells = super::labelled_values(text, "b");
        assert_eq!(cells, vec![("l=\"x\"".to_string(), 4.0)]);
        assert_eq!(super::label(&cells[0].0, "l"), Some("x"));
        assert_eq!(super::label(&cells[0].0, "m"), None);
    }
}

//! The dashboard: static files embedded in the binary (`bench/static/`), served at `/` and
//! `/static/{file}`. The page talks only to this server's API; uPlot is vendored
//! (`bench/static/vendor/uplot/README.md`), nothing is loaded from elsewhere at run time.

use axum::extract::rejection::PathRejection;
use axum::extract::Path;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};

use super::api::{error, path_rejection};

const INDEX: &str = include_str!("../../static/index.html");

/// `(name, content type, bytes)` of every file under `/static/`.
const FILES: &[(&str, &str, &str)] = &[
    (
        "app.js",
        "text/javascript; charset=utf-8",
        include_str!("../../static/app.js"),
    ),
    (
        "app.css",
        "text/css; charset=utf-8",
        include_str!("../../static/app.css"),
    ),
    (
        "uPlot.iife.min.js",
        "text/javascript; charset=utf-8",
        include_str!("../../static/vendor/uplot/uPlot.iife.min.js"),
    ),
    (
        "uPlot.min.css",
        "text/css; charset=utf-8",
        include_str!("../../static/vendor/uplot/uPlot.min.css"),
    ),
    (
        "uPlot.LICENSE",
        "text/plain; charset=utf-8",
        include_str!("../../static/vendor/uplot/LICENSE"),
    ),
];

/// The names `/static/{file}` serves.
pub const FILE_NAMES: [&str; 5] = [
    "app.js",
    "app.css",
    "uPlot.iife.min.js",
    "uPlot.min.css",
    "uPlot.LICENSE",
];

/// `GET /`.
pub async fn index() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        INDEX,
    )
        .into_response()
}

/// `GET /static/{file}`: only the fixed names above, never a path.
pub async fn file(name: Result<Path<String>, PathRejection>) -> Response {
    let Path(name) = match name {
        Ok(n) => n,
        Err(r) => return path_rejection(r),
    };
    match FILES.iter().find(|(n, _, _)| *n == name) {
        Some((_, ty, body)) => (
            [
                (header::CONTENT_TYPE, *ty),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            *body,
        )
            .into_response(),
        None => error(
            StatusCode::NOT_FOUND,
            format!("no file `{name}` (the dashboard is at /)"),
        ),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn file_names_are_the_served_files() {
        let served: Vec<&str> = super::FILES.iter().map(|f| f.0).collect();
        assert_eq!(served, super::FILE_NAMES);
    }
}

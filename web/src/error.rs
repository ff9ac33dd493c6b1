//! The one error type of the dashboard's API, and how each kind answers over HTTP: a status and
//! `{"error": "...", "kind": "..."}`, so the front end can show an error card with the reason.

use std::path::Path;

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use taco_proto::ErrorCode;

use crate::mcap_index::IndexError;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ApiError {
    #[error("{0}")]
    BadRequest(String),
    #[error("{0}")]
    NotFound(String),
    /// The file is there but cannot be read (partial, corrupt, cut short).
    #[error("{0}")]
    Broken(String),
    #[error("this dashboard needs its token (--token): send `Authorization: Bearer <token>`")]
    Unauthorized,
    #[error("{0}")]
    Forbidden(String),
    /// The request conflicts with the state of things (an episode still being recorded, a
    /// robot that is not calibrated).
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    Internal(String),
}

impl ApiError {
    /// An I/O error on `path`: a missing file is `NotFound`, anything else `Internal`.
    pub fn io(op: &str, path: &Path, e: &std::io::Error) -> Self {
        if e.kind() == std::io::ErrorKind::NotFound {
            Self::NotFound(format!("{} does not exist", path.display()))
        } else {
            Self::Internal(format!("{op} {}: {e}", path.display()))
        }
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Self::BadRequest(_) => "bad_request",
            Self::NotFound(_) => "not_found",
            Self::Broken(_) => "broken",
            Self::Unauthorized => "unauthorized",
            Self::Forbidden(_) => "forbidden",
            Self::Conflict(_) => "conflict",
            Self::Internal(_) => "internal",
        }
    }

    pub fn status(&self) -> StatusCode {
        match self {
            Self::BadRequest(_) => StatusCode::BAD_REQUEST,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Broken(_) => StatusCode::UNPROCESSABLE_ENTITY,
            Self::Unauthorized => StatusCode::UNAUTHORIZED,
            Self::Forbidden(_) => StatusCode::FORBIDDEN,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }
}

/// How a file that cannot be read through its index answers: a missing file (here, or at the
/// dataset service) is `NotFound`, bytes that are not a readable MCAP file are `Broken`, any
/// other failure to get the bytes is `Internal`.
impl From<IndexError> for ApiError {
    fn from(e: IndexError) -> Self {
        match e {
            IndexError::Io { op, path, source } => Self::io(op, &path, &source),
            IndexError::Remote { key, source } if source.code() == Some(ErrorCode::NotFound) => {
                Self::NotFound(key)
            }
            e @ IndexError::Remote { .. } => Self::Internal(e.to_string()),
            e @ (IndexError::Mcap { .. } | IndexError::Broken(_)) => Self::Broken(e.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if matches!(self, Self::Internal(_)) {
            tracing::warn!(error = %self, "request failed");
        }
        let body = serde_json::json!({ "error": self.to_string(), "kind": self.kind() });
        (self.status(), Json(body)).into_response()
    }
}

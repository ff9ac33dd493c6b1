//! Curation: an edit of one episode (tags, verdict, notes, excluded) or of many at once, as
//! the dashboard's JSON takes it, turned into the `taco.CurationEdit` that the store applies to
//! the sidecar (here, or at the dataset service over `--remote`). Edits are validated before
//! anything is written, and an episode still being recorded is refused.

use std::sync::PoisonError;

use serde::{Deserialize, Serialize};
use taco_dataset::Sidecar;
use taco_proto::CurationEdit;

use super::{EpisodeSummary, Episodes};
use crate::error::ApiError;
use crate::store::apply_curation;

/// A curation edit: fields left out are unchanged.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurationPatch {
    pub tags: Option<Vec<String>>,
    /// `null` clears the verdict; absent leaves it.
    #[serde(default, deserialize_with = "some_option")]
    pub success: Option<Option<bool>>,
    pub notes: Option<String>,
    pub excluded: Option<bool>,
    #[serde(default)]
    pub add_tags: Vec<String>,
    #[serde(default)]
    pub remove_tags: Vec<String>,
}

/// Tells `"field": null` (Some(None)) from an absent field (None).
fn some_option<'de, D, T>(d: D) -> Result<Option<Option<T>>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<T>::deserialize(d).map(Some)
}

/// An episode named in a bulk request.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq, Eq)]
pub struct EpisodeRef {
    pub dataset: String,
    pub id: String,
}

/// A bulk edit: `{"episodes": [...], ...the fields of a [`CurationPatch`]}`.
#[derive(Debug, Clone)]
pub struct BulkRequest {
    pub episodes: Vec<EpisodeRef>,
    pub patch: CurationPatch,
}

impl BulkRequest {
    /// Parses a bulk edit strictly: an unknown field (a typo) is an error, never ignored.
    pub fn from_json(mut v: serde_json::Value) -> Result<Self, ApiError> {
        let obj = v
            .as_object_mut()
            .ok_or_else(|| ApiError::BadRequest("a bulk edit is a JSON object".into()))?;
        let episodes = obj
            .remove("episodes")
            .ok_or_else(|| ApiError::BadRequest("a bulk edit names its `episodes`".into()))?;
        let episodes = serde_json::from_value(episodes)
            .map_err(|e| ApiError::BadRequest(format!("episodes: {e}")))?;
        let patch = serde_json::from_value(v).map_err(|e| ApiError::BadRequest(e.to_string()))?;
        Ok(Self { episodes, patch })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct BulkError {
    pub dataset: String,
    pub id: String,
    pub error: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct BulkReply {
    pub updated: usize,
    pub errors: Vec<BulkError>,
}

impl CurationPatch {
    /// The edit as the dataset service takes it (`success: null` → `clear_success`).
    pub fn to_edit(&self, episode_id: &str) -> CurationEdit {
        CurationEdit {
            episode_id: episode_id.to_owned(),
            tags: self.tags.clone(),
            add_tags: self.add_tags.clone(),
            remove_tags: self.remove_tags.clone(),
            success: self.success.flatten(),
            clear_success: matches!(self.success, Some(None)),
            notes: self.notes.clone(),
            excluded: self.excluded,
        }
    }

    /// Applies the edit to a sidecar, validating every field first (nothing changes on error).
    pub fn apply(&self, s: &mut Sidecar) -> Result<(), ApiError> {
        apply_curation(&self.to_edit(&s.episode_id), s)
    }
}

impl Episodes {
    /// Applies a curation edit to an episode's sidecar (written atomically) and returns its row.
    pub fn curate(
        &self,
        dataset: &str,
        id: &str,
        patch: &CurationPatch,
    ) -> Result<EpisodeSummary, ApiError> {
        let listed = self.listed(dataset, id)?;
        if listed.partial {
            // The recorder or the salvage writes this episode's sidecar when it finishes it;
            // an edit now would be overwritten.
            return Err(ApiError::Conflict(format!(
                "episode {id} is still being recorded (or awaits salvage): curate it once it \
                 is finished"
            )));
        }
        {
            let _one_writer = self.curation.lock().unwrap_or_else(PoisonError::into_inner);
            let edit = patch.to_edit(&listed.id.to_string());
            self.store.curate(dataset, &edit)?;
        }
        tracing::info!(dataset, episode = id, "curation saved");
        Ok(self.summary(&listed))
    }

    /// A curation edit on many episodes; each one is written on its own (one failing does
    /// not stop the others).
    pub fn bulk(&self, req: &BulkRequest) -> Result<BulkReply, ApiError> {
        // An invalid edit is refused once, before any episode changes.
        req.patch.apply(&mut Sidecar::default())?;
        let mut updated = 0;
        let mut errors = Vec::new();
        for e in &req.episodes {
            match self.curate(&e.dataset, &e.id, &req.patch) {
                Ok(_) => updated += 1,
                Err(err) => errors.push(BulkError {
                    dataset: e.dataset.clone(),
                    id: e.id.clone(),
                    error: err.to_string(),
                }),
            }
        }
        Ok(BulkReply { updated, errors })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn curation_patches_validate_before_changing_anything() {
        let mut s = Sidecar {
            tags: vec!["a".into()],
            success: Some(true),
            ..Sidecar::default()
        };
        let p: CurationPatch =
            serde_json::from_str(r#"{"add_tags": [" b ", "a"], "notes": "n"}"#).unwrap();
        p.apply(&mut s).unwrap();
        assert_eq!(s.tags, ["a", "b"]);
        assert_eq!(s.success, Some(true), "absent success is unchanged");
        let clear: CurationPatch = serde_json::from_str(r#"{"success": null}"#).unwrap();
        clear.apply(&mut s).unwrap();
        assert_eq!(s.success, None);
        let bad: CurationPatch =
            serde_json::from_str(r#"{"tags": ["ok", ""], "excluded": true}"#).unwrap();
        assert!(bad.apply(&mut s).is_err());
        assert!(!s.excluded && s.tags == ["a", "b"], "nothing changed");
        assert!(serde_json::from_str::<CurationPatch>(r#"{"colour": 1}"#).is_err());
    }
}

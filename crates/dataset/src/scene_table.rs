//! [`SceneTable`]: an adapter's scenes, each with its [`SceneInfo`], its own data and its frame
//! records, looked up by index with a typed [`IndexError`] for an index past the end.

use crate::SceneInfo;

/// A scene or frame index past the end of a [`SceneTable`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IndexError {
    /// A scene index past the end.
    #[error("scene {index} requested but the dataset has {count} scenes")]
    Scene {
        /// The requested index.
        index: usize,
        /// The number of scenes.
        count: usize,
    },
    /// A frame index past the end of its scene.
    #[error("frame {index} of scene {scene} ({name}) requested but it has {count} frames")]
    Frame {
        /// The scene's index.
        scene: usize,
        /// The scene's name ([`SceneInfo::name`]).
        name: String,
        /// The requested frame index.
        index: usize,
        /// The number of frames of the scene.
        count: usize,
    },
}

/// The scenes of a dataset in a stable order: per scene a [`SceneInfo`], the adapter's scene
/// data `S` and the frame records `F`, one per frame.
///
/// [`SceneInfo::frames`] always equals the number of records: [`SceneTable::push`] sets it.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneTable<S, F> {
    infos: Vec<SceneInfo>,
    scenes: Vec<(S, Vec<F>)>,
}

impl<S, F> Default for SceneTable<S, F> {
    fn default() -> Self {
        Self::new()
    }
}

impl<S, F> SceneTable<S, F> {
    /// An empty table.
    #[must_use]
    pub fn new() -> Self {
        Self {
            infos: Vec::new(),
            scenes: Vec::new(),
        }
    }

    /// Appends a scene named `name` with its `warnings`, data and frame records; its index is
    /// the number of scenes before it.
    pub fn push(&mut self, name: impl Into<String>, warnings: Vec<String>, scene: S, frames: Vec<F>) {
        self.infos.push(SceneInfo {
            name: name.into(),
            frames: frames.len(),
            warnings,
        });
        self.scenes.push((scene, frames));
    }

    /// The number of scenes.
    #[must_use]
    pub fn len(&self) -> usize {
        self.scenes.len()
    }

    /// Whether there are no scenes.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.scenes.is_empty()
    }

    /// What is known of every scene, in order (what [`crate::DrivingDataset::scenes`] returns).
    #[must_use]
    pub fn infos(&self) -> &[SceneInfo] {
        &self.infos
    }

    /// The data of scene `scene`.
    ///
    /// # Errors
    /// [`IndexError::Scene`] for an index past the end.
    pub fn scene(&self, scene: usize) -> Result<&S, IndexError> {
        self.entry(scene).map(|(data, _)| data)
    }

    /// The frame records of scene `scene`.
    ///
    /// # Errors
    /// [`IndexError::Scene`] for an index past the end.
    pub fn frames(&self, scene: usize) -> Result<&[F], IndexError> {
        self.entry(scene).map(|(_, frames)| frames.as_slice())
    }

    /// The record of frame `index` of scene `scene`.
    ///
    /// # Errors
    /// [`IndexError::Scene`] for a scene index past the end, [`IndexError::Frame`] for a frame
    /// index past the end of the scene.
    pub fn frame(&self, scene: usize, index: usize) -> Result<&F, IndexError> {
        self.scene_and_frame(scene, index).map(|(_, frame)| frame)
    }

    /// The data of scene `scene` and the record of its frame `index`.
    ///
    /// # Errors
    /// As [`Self::frame`].
    pub fn scene_and_frame(&self, scene: usize, index: usize) -> Result<(&S, &F), IndexError> {
        let (data, frames) = self.entry(scene)?;
        let frame = frames.get(index).ok_or_else(|| IndexError::Frame {
            scene,
            name: self.infos[scene].name.clone(),
            index,
            count: frames.len(),
        })?;
        Ok((data, frame))
    }

    /// Every scene in order: its info, its data and its frame records.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = (&SceneInfo, &S, &[F])> {
        self.infos
            .iter()
            .zip(&self.scenes)
            .map(|(info, (data, frames))| (info, data, frames.as_slice()))
    }

    fn entry(&self, scene: usize) -> Result<&(S, Vec<F>), IndexError> {
        self.scenes.get(scene).ok_or(IndexError::Scene {
            index: scene,
            count: self.scenes.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two scenes: `a` with frames 10, 11, 12 and `b` with none.
    fn table() -> SceneTable<&'static str, u32> {
        let mut t = SceneTable::new();
        t.push("a", vec!["a warning".to_owned()], "data a", vec![10, 11, 12]);
        t.push("b", Vec::new(), "data b", Vec::new());
        t
    }

    #[test]
    fn lookups_in_range_return_the_pushed_values() {
        let t = table();
        assert_eq!((t.len(), t.is_empty()), (2, false));
        assert_eq!(t.scene(1), Ok(&"data b"));
        assert_eq!(t.frames(0), Ok([10, 11, 12].as_slice()));
        assert_eq!(t.frame(0, 2), Ok(&12));
        assert_eq!(t.scene_and_frame(0, 0), Ok((&"data a", &10)));
        assert_eq!(
            t.infos(),
            [
                SceneInfo {
                    name: "a".into(),
                    frames: 3,
                    warnings: vec!["a warning".into()],
                },
                SceneInfo {
                    name: "b".into(),
                    frames: 0,
                    warnings: vec![],
                },
            ]
        );
        let seen: Vec<_> = t.iter().map(|(i, s, f)| (i.name.as_str(), *s, f.len())).collect();
        assert_eq!(seen, [("a", "data a", 3), ("b", "data b", 0)]);
        assert_eq!(t.iter().len(), 2);
    }

    #[test]
    fn a_scene_past_the_end_is_a_scene_error() {
        let t = table();
        let scene = IndexError::Scene { index: 2, count: 2 };
        assert_eq!(t.scene(2), Err(scene.clone()));
        assert_eq!(t.frames(2), Err(scene.clone()));
        assert_eq!(t.frame(2, 0), Err(scene));
        assert_eq!(
            t.scene_and_frame(usize::MAX, 0),
            Err(IndexError::Scene {
                index: usize::MAX,
                count: 2
            })
        );
    }

    #[test]
    fn a_frame_past_the_end_is_a_frame_error_naming_the_scene() {
        let t = table();
        assert_eq!(
            t.frame(0, 3),
            Err(IndexError::Frame {
                scene: 0,
                name: "a".into(),
                index: 3,
                count: 3
            })
        );
        assert_eq!(
            t.scene_and_frame(1, 0),
            Err(IndexError::Frame {
                scene: 1,
                name: "b".into(),
                index: 0,
                count: 0
            })
        );
    }

    #[test]
    fn an_empty_table_has_no_scene() {
        let t = SceneTable::<(), ()>::default();
        assert_eq!(
            (t.len(), t.is_empty(), t.infos().len(), t.iter().len()),
            (0, true, 0, 0)
        );
        assert_eq!(t.scene(0), Err(IndexError::Scene { index: 0, count: 0 }));
        assert_eq!(t.frame(0, 0), Err(IndexError::Scene { index: 0, count: 0 }));
    }

    #[test]
    fn the_messages_name_the_indices_and_the_counts() {
        let t = table();
        let scene = t.scene(5).expect_err("past the end").to_string();
        assert_eq!(scene, "scene 5 requested but the dataset has 2 scenes");
        let frame = t.frame(0, 7).expect_err("past the end").to_string();
        assert_eq!(frame, "frame 7 of scene 0 (a) requested but it has 3 frames");
    }
}

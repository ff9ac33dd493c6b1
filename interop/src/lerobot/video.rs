//! Camera streams as MP4 files through an `ffmpeg` process: the encoder is fed raw RGB frames
//! on its stdin (one file per episode and camera, frame `i` at `i / fps` seconds, what
//! LeRobot's decoders seek by); the decoder hands back a range of frames as raw RGB for
//! `taco import lerobot`. Debian's ffmpeg is installed by `make setup`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

/// How camera streams are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VideoCodec {
    /// H.264 (libx264, yuv420p, CRF 18, near-transparent): every player decodes it.
    H264,
    /// AV1 (libsvtav1, yuv420p, CRF 30): LeRobot's own default, smaller still.
    Av1,
    /// Lossless RGB H.264 (libx264rgb, QP 0): decodes to the exported pixels exactly.
    Lossless,
}

impl VideoCodec {
    /// `video.codec` and `video.pix_fmt` as LeRobot's info.json states them.
    pub fn info(self) -> (&'static str, &'static str) {
        match self {
            Self::H264 => ("h264", "yuv420p"),
            Self::Av1 => ("av1", "yuv420p"),
            Self::Lossless => ("h264", "rgb24"),
        }
    }

    fn encoder_args(self) -> &'static [&'static str] {
        // A key frame every 2 frames, as LeRobot encodes: training reads frames at random.
        match self {
            Self::H264 => &[
                "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "18", "-g", "2",
            ],
            Self::Av1 => &[
                "-c:v",
                "libsvtav1",
                "-pix_fmt",
                "yuv420p",
                "-crf",
                "30",
                "-g",
                "2",
            ],
            Self::Lossless => &[
                "-c:v",
                "libx264rgb",
                "-pix_fmt",
                "rgb24",
                "-qp",
                "0",
                "-g",
                "2",
            ],
        }
    }

    /// yuv420p halves the chroma resolution: both sides must be even.
    fn needs_even_size(self) -> bool {
        !matches!(self, Self::Lossless)
    }
}

/// Why a camera stream could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("cannot start {ffmpeg}: install ffmpeg (`make setup` installs Debian's)")]
    Spawn {
        ffmpeg: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path}: a {width}×{height} frame cannot be encoded as yuv420p (odd size); use --video lossless"
    )]
    OddSize {
        path: PathBuf,
        width: u32,
        height: u32,
    },
    #[error("{path}: frame {index} is {got} bytes, not {want} ({width}×{height} rgb)")]
    FrameSize {
        path: PathBuf,
        index: u64,
        got: usize,
        want: usize,
        width: u32,
        height: u32,
    },
    #[error("{path}: {what}")]
    Decode { path: PathBuf, what: String },
    #[error("{path}: ffmpeg failed ({status}): {stderr}")]
    Failed {
        path: PathBuf,
        status: String,
        stderr: String,
    },
}

/// A running ffmpeg: what the encoder and the decoder share — spawning, waiting for a clean
/// exit, and on failure its own words; never left running when dropped.
#[derive(Debug)]
struct Ffmpeg {
    /// `None` once waited for or failed.
    child: Option<Child>,
    /// The file it writes or reads, for errors.
    path: PathBuf,
}

impl Ffmpeg {
    fn spawn(ffmpeg: &Path, cmd: &mut Command, path: &Path) -> Result<Self, VideoError> {
        let child = cmd
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|source| VideoError::Spawn {
                ffmpeg: ffmpeg.to_owned(),
                source,
            })?;
        Ok(Self {
            child: Some(child),
            path: path.to_owned(),
        })
    }

    fn child(&mut self) -> Option<&mut Child> {
        self.child.as_mut()
    }

    /// Waits for ffmpeg to exit (its input closed, or its output read) and checks it succeeded.
    fn wait(&mut self) -> Result<(), VideoError> {
        let Some(child) = self.child.take() else {
            return Err(self.fail());
        };
        let out = child.wait_with_output().map_err(|e| VideoError::Failed {
            path: self.path.clone(),
            status: "not waited for".into(),
            stderr: e.to_string(),
        })?;
        if out.status.success() {
            return Ok(());
        }
        Err(VideoError::Failed {
            path: self.path.clone(),
            status: out.status.to_string(),
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_owned(),
        })
    }

    /// Stops ffmpeg and says why it failed, in its own words.
    fn fail(&mut self) -> VideoError {
        let (mut stderr, mut status) = (String::new(), "already failed".to_owned());
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            if let Some(mut e) = child.stderr.take() {
                let _ = std::io::Read::read_to_string(&mut e, &mut stderr);
            }
            status = child
                .wait()
                .map_or_else(|e| e.to_string(), |s| s.to_string());
        }
        VideoError::Failed {
            path: self.path.clone(),
            status,
            stderr: stderr.trim().to_owned(),
        }
    }
}

impl Drop for Ffmpeg {
    fn drop(&mut self) {
        // Dropped on an error path: never leave ffmpeg running.
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// One MP4 being written.
#[derive(Debug)]
pub struct Encoder {
    /// Declared first: closed before the process is waited for or killed.
    stdin: Option<ChildStdin>,
    ffmpeg: Ffmpeg,
    width: u32,
    height: u32,
    frames: u64,
}

impl Encoder {
    /// Starts ffmpeg writing `path` from `width × height` RGB frames at `fps`.
    pub fn start(
        ffmpeg: &Path,
        path: &Path,
        width: u32,
        height: u32,
        fps: u32,
        codec: VideoCodec,
    ) -> Result<Self, VideoError> {
        if codec.needs_even_size() && (width % 2 == 1 || height % 2 == 1) {
            return Err(VideoError::OddSize {
                path: path.to_owned(),
                width,
                height,
            });
        }
        let mut cmd = Command::new(ffmpeg);
        cmd.args(["-hide_banner", "-loglevel", "error", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-s", &format!("{width}x{height}")])
            .args(["-framerate", &fps.to_string(), "-i", "pipe:0"])
            .args(codec.encoder_args())
            .args(["-an", "-f", "mp4"])
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::null());
        let mut ffmpeg = Ffmpeg::spawn(ffmpeg, &mut cmd, path)?;
        let stdin = ffmpeg.child().and_then(|c| c.stdin.take());
        Ok(Self {
            stdin,
            ffmpeg,
            width,
            height,
            frames: 0,
        })
    }

    /// Appends one frame (`width·height·3` bytes, rgb8).
    pub fn push(&mut self, rgb: &[u8]) -> Result<(), VideoError> {
        let want = self.width as usize * self.height as usize * 3;
        if rgb.len() != want {
            return Err(VideoError::FrameSize {
                path: self.ffmpeg.path.clone(),
                index: self.frames,
                got: rgb.len(),
                want,
                width: self.width,
                height: self.height,
            });
        }
        let written = self.stdin.as_mut().map(|s| s.write_all(rgb));
        if let Some(Err(_)) | None = written {
            // ffmpeg has gone: its own message says why.
            self.stdin = None;
            return Err(self.ffmpeg.fail());
        }
        self.frames += 1;
        Ok(())
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Ends the stream and waits for ffmpeg to finish the file.
    pub fn finish(mut self) -> Result<u64, VideoError> {
        self.stdin = None;
        self.ffmpeg.wait()?;
        Ok(self.frames)
    }
}

/// One camera's frames read back from an MP4 as rgb8, from a start time for a frame count
/// (LeRobot keeps several episodes in one file, each from its `from_timestamp`).
#[derive(Debug)]
pub struct Decoder {
    /// Declared first: closed before the process is waited for or killed.
    stdout: Option<ChildStdout>,
    ffmpeg: Ffmpeg,
    frame_bytes: usize,
    frames: u64,
    read: u64,
}

impl Decoder {
    /// Starts ffmpeg decoding `frames` frames of `width × height` from `from_s` seconds on.
    pub fn start(
        ffmpeg: &Path,
        path: &Path,
        from_s: f64,
        frames: u64,
        (width, height): (u32, u32),
    ) -> Result<Self, VideoError> {
        let mut cmd = Command::new(ffmpeg);
        cmd.args(["-hide_banner", "-loglevel", "error", "-nostdin"]);
        if from_s > 0.0 {
            // Before -i with decoding, seeking is frame-exact (decodes from the keyframe before).
            cmd.args(["-ss", &format!("{from_s:.6}")]);
        }
        cmd.arg("-i")
            .arg(path)
            .args(["-map", "0:v:0", "-frames:v", &frames.to_string()])
            // Every decoded frame once: no duplicates or drops to match a nominal rate.
            .args([
                "-fps_mode",
                "passthrough",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "rgb24",
                "pipe:1",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped());
        let mut ffmpeg = Ffmpeg::spawn(ffmpeg, &mut cmd, path)?;
        let stdout = ffmpeg.child().and_then(|c| c.stdout.take());
        Ok(Self {
            stdout,
            ffmpeg,
            frame_bytes: width as usize * height as usize * 3,
            frames,
            read: 0,
        })
    }

    /// The next frame, rgb8.
    pub fn next_frame(&mut self) -> Result<Vec<u8>, VideoError> {
        let mut frame = vec![0; self.frame_bytes];
        let got = match self.stdout.as_mut() {
            Some(out) => std::io::Read::read_exact(out, &mut frame).is_ok(),
            None => false,
        };
        if !got {
            self.stdout = None;
            return Err(match self.ffmpeg.fail() {
                VideoError::Failed { ref stderr, .. } if stderr.is_empty() => VideoError::Decode {
                    path: self.ffmpeg.path.clone(),
                    what: format!(
                        "the video ends after {} of {} frames (or its frames are smaller than the dataset's features say)",
                        self.read, self.frames
                    ),
                },
                e => e,
            });
        }
        self.read += 1;
        Ok(frame)
    }

    /// Checks that the stream held exactly the frames asked for, and waits for ffmpeg.
    pub fn finish(mut self) -> Result<(), VideoError> {
        let mut rest = Vec::new();
        if let Some(mut out) = self.stdout.take() {
            let _ = std::io::Read::read_to_end(&mut out, &mut rest);
        }
        self.ffmpeg.wait()?;
        if !rest.is_empty() {
            return Err(VideoError::Decode {
                path: self.ffmpeg.path.clone(),
                what: format!(
                    "{} bytes beyond {} frames: its frames are larger than the dataset's features say",
                    rest.len(),
                    self.frames
                ),
            });
        }
        Ok(())
    }
}

#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::style::{FontStyle, RGBColor};

/// Red (tab10): the first series, x.
pub const RED: RGBColor = RGBColor(214, 39, 40);
/// Green (tab10): the second series, y.
pub const GREEN: RGBColor = RGBColor(44, 160, 44);
/// Blue (tab10): the third series, z.
pub const BLUE: RGBColor = RGBColor(31, 119, 180);
/// Orange (tab10).
pub const ORANGE: RGBColor = RGBColor(255, 127, 14);
/// Purple (tab10).
pub const PURPLE: RGBColor = RGBColor(148, 103, 189);
/// Cyan (tab10).
pub const CYAN: RGBColor = RGBColor(23, 190, 207);
/// Grey: context drawn under the data (a car's wireframe).
pub const GREY: RGBColor = RGBColor(90, 90, 90);

/// The series colours, in order: series `i` is drawn in [`series_colour`]`(i)`.
pub const PALETTE: [RGBColor; 6] = [RED, GREEN, BLUE, ORANGE, PURPLE, CYAN];

/// The colour of series `i` (the palette again after its sixth colour).
pub const fn series_colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The font family every plot's text is drawn in: the name the font is registered under.
pub const FONT_FAMILY: &str = "sans-serif";

/// Font files [`ensure_font`] tries in order after `$CROSSVS_FONT`.
pub const FONT_CANDIDATES: [&str; 6] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
];

/// Where Debian's fonts-dejavu-core puts its sans-serif font: the first candidate.
pub const DEFAULT_FONT_PATH: &str = FONT_CANDIDATES[0];

/// Why no font is registered for the plots' text.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FontError {
    /// [`ensure_font`] found no file that loads.
    #[error(
        "no TrueType font found for the plots (set CROSSVS_FONT to a .ttf file, or install \
         Debian's fonts-dejavu-core); tried: {tried}"
    )]
    NotFound {
        /// The paths tried, comma-separated.
        tried: String,
    },
    /// The file given to [`register_font`] could not be read.
    #[error("no font registered for plot text (reading {}: {reason})", path.display())]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The I/O error, in words.
        reason: String,
    },
    /// The file given to [`register_font`] is not a font plotters can draw with.
    #[error(
        "no font registered for plot text ({} is not a TrueType/OpenType font)",
        path.display()
    )]
    NotAFont {
        /// The file.
        path: PathBuf,
    },
    /// Neither [`ensure_font`] nor [`register_font`] was called.
    #[error("no font registered for plot text (register_font was not called)")]
    NotRegistered,
}

/// The process's font: the first registration's outcome.
static FONT: OnceLock<Result<PathBuf, FontError>> = OnceLock::new();

/// Reads the font file at `path` and registers it as [`FONT_FAMILY`].
fn load(path: &Path) -> Result<(), FontError> {
    let bytes = std::fs::read(path).map_err(|e| FontError::Unreadable {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    // plotters keeps a `&'static` reference to the font: the bytes live for the process.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, bytes).map_err(|_| {
        FontError::NotAFont {
            path: path.to_path_buf(),
        }
    })
}

/// Registers the plot font once per process: `$CROSSVS_FONT` if set, else the first of
/// [`FONT_CANDIDATES`] that loads; the file used. When a font was registered (or refused)
/// before, by this or by [`register_font`], that outcome.
pub fn ensure_font() -> Result<PathBuf, FontError> {
    FONT.get_or_init(|| {
        let mut tried = Vec::new();
        let env = std::env::var_os("CROSSVS_FONT").map(PathBuf::from);
        for path in env
            .into_iter()
            .chain(FONT_CANDIDATES.iter().map(PathBuf::from))
        {
            tried.push(path.display().to_string());
            if load(&path).is_ok() {
                return Ok(path);
            }
        }
        Err(FontError::NotFound {
            tried: tried.join(", "),
        })
    })
    .clone()
}

/// Registers the font file at `path` as the plot font, once per process; the file. When a
/// font was registered (or refused) before, by this or by [`ensure_font`], that outcome.
pub fn register_font(path: &Path) -> Result<PathBuf, FontError> {
    FONT.get_or_init(|| load(path).map(|()| path.to_path_buf()))
        .clone()
}

/// The registered plot font, or why there is none.
pub fn font_ready() -> Result<PathBuf, FontError> {
    FONT.get().cloned().unwrap_or(Err(FontError::NotRegistered))
}

/// Why a plot was not written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No font for the plot's text.
    #[error(transparent)]
    NoFont(#[from] FontError),
    /// plotters failed while drawing or encoding.
    #[error("drawing {path}: {message}")]
    Draw {
        /// The PNG being written.
        path: PathBuf,
        /// plotters' error.
        message: String,
    },
}

/// What a drawing closure returns: plotters' errors, boxed.
pub type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Draws the picture at `path` with `draw`; the path, or the error naming the file.
pub fn draw_png(path: &Path, draw: impl FnOnce(&Path) -> DrawResult) -> Result<PathBuf, PlotError> {
    draw(path).map_err(|e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    Ok(path.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_colours_go_round_the_palette() {
        assert_eq!(series_colour(0), RED);
        assert_eq!(series_colour(2), BLUE);
        assert_eq!(series_colour(5), CYAN);
        assert_eq!(series_colour(6), RED);
        assert_eq!(DEFAULT_FONT_PATH, FONT_CANDIDATES[0]);
    }

    #[test]
    fn font_errors_say_what_was_tried_and_the_remedy() {
        let e = FontError::NotFound {
            tried: "/a.ttf, /b.ttf".into(),
        };
        assert!(e.to_string().contains("fonts-dejavu-core") && e.to_string().ends_with("/b.ttf"));
        let e = FontError::NotAFont {
            path: "/x.txt".into(),
        };
        assert_eq!(
            e.to_string(),
            "no font registered for plot text (/x.txt is not a TrueType/OpenType font)"
        );
        assert_eq!(
            PlotError::from(FontError::NotRegistered).to_string(),
            "no font registered for plot text (register_font was not called)"
        );
    }

    #[test]
    fn one_registration_per_process_and_a_drawing_error_names_the_file() {
        // Whatever this machine has: the outcome holds for the process.
        let first = register_font(Path::new("/nonexistent/crossvs-font.ttf"));
        assert!(matches!(first, Err(FontError::Unreadable { .. })));
        assert_eq!(font_ready(), first);
        assert_eq!(ensure_font(), first);
        let e = draw_png(Path::new("/tmp/p.png"), |_| Err("no room".into())).unwrap_err();
        assert_eq!(e.to_string(), "drawing /tmp/p.png: no room");
    }
}

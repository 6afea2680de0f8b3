//! Writing BVH text: the hierarchy and motion lines (finite values only).

use super::*;

impl Bvh {
    /// The text of this file, numbers with six decimals.
    pub fn to_text(&self) -> String {
        let mut s = self.header_text(self.frames.len());
        for f in &self.frames {
            write_motion_line(&mut s, f);
        }
        s
    }

    /// Everything before the motion lines, for a file of `frames` frames (for writers that
    /// stream the motion lines separately).
    pub fn header_text(&self, frames: usize) -> String {
        let mut s = String::from("HIERARCHY\n");
        for (i, j) in self.joints.iter().enumerate() {
            if j.parent.is_none() {
                self.write_joint(&mut s, i, 0);
            }
        }
        let _ = writeln!(s, "MOTION\nFrames: {frames}");
        let _ = writeln!(s, "Frame Time: {:.6}", self.frame_time);
        s
    }

    fn write_joint(&self, s: &mut String, i: usize, depth: usize) {
        let j = &self.joints[i];
        let ind = "\t".repeat(depth);
        let kind = if j.parent.is_none() { "ROOT" } else { "JOINT" };
        let _ = writeln!(s, "{ind}{kind} {}\n{ind}{{", j.name);
        let _ = writeln!(
            s,
            "{ind}\tOFFSET {:.6} {:.6} {:.6}",
            j.offset.x, j.offset.y, j.offset.z
        );
        let names: Vec<_> = j.channels.iter().map(|c| c.name()).collect();
        let _ = writeln!(s, "{ind}\tCHANNELS {} {}", names.len(), names.join(" "));
        for c in self.children(i).collect::<Vec<_>>() {
            self.write_joint(s, c, depth + 1);
        }
        if let Some(e) = j.end_site {
            let _ = writeln!(
                s,
                "{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {:.6} {:.6} {:.6}\n{ind}\t}}",
                e.x, e.y, e.z
            );
        }
        let _ = writeln!(s, "{ind}}}");
    }
}

/// One motion line, values separated by spaces, six decimals.
/// A value that is not finite (it cannot come from a checked calibration and frame, but a
/// file must never carry one) is written as 0.
pub fn write_motion_line(s: &mut String, values: &[f64]) {
    for (k, v) in values.iter().enumerate() {
        if k > 0 {
            s.push(' ');
        }
        let v = if v.is_finite() { *v } else { 0.0 };
        let _ = write!(s, "{v:.6}");
    }
    s.push('\n');
}

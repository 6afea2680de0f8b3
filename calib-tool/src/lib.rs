//! `flextrack-calib`: the calibration of the paper's section 3, which makes nodes
//! interchangeable: the subject holds a T-pose and a few gestures; every node's transform
//! quaternion `Q_T = Q_C ⊗ Q_P*` gives a 2-D feature per gesture; a linear SVM model decides
//! which node sits on which segment; the poses also give each node's strapping rotation.
//!
//! - [`actors`]: several actors taking the poses one after another: whose nodes moved.
//! - [`features`]: captures, transform quaternions, turn compensation.
//! - [`model`]: the gestures' classes and the model's dividing lines.
//! - [`classify`]: scores, assignment, trust, strapping.
//! - [`walk`]: binding from a walk (the walk's features, the walk model, the binding and the
//!   gestures that settle what the walk could not).
//! - [`session`]: what every live procedure shares: the service check, the prompts, the
//!   window of recent samples (one REPEAT rule).
//! - [`live`]: the guided procedure against a running service (poses, or a walk).
//! - [`reset`]: the one-second re-alignment (strapping and heading) from a held T- or I-pose,
//!   bindings kept.
//!
//! Training and evaluation on virtual subjects live in `flextrack-calib-lab` (the only part
//! that needs the emulator): this crate does not depend on `flextrack-sim`.

pub mod actors;
pub mod classify;
pub mod features;
pub mod from_recording;
pub mod live;
pub mod model;
pub mod reset;
pub mod session;
pub mod walk;

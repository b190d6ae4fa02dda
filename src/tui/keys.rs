//! Keyboard teleoperation: keys move the operator's stick axes; axes decay smoothly when no key
//! repeats (most terminals report no key release), or are held until release where the terminal
//! speaks the kitty keyboard protocol.

use crate::control::OperatorInput;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

/// The axes: roll, pitch, yaw rate, climb.
pub const AXES: usize = 4;
/// Deflection a key gives each axis (full stick is too much for a keyboard).
pub const AXIS_DEFLECTION: [f32; AXES] = [0.35, 0.35, 0.6, 0.7];
/// Control steps an axis holds after a key event before it starts to decay.
pub const HOLD_STEPS: u64 = 3;
/// Fraction an axis keeps per control step while decaying.
pub const DECAY_PER_STEP: f32 = 0.8;

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KeyAction {
    /// Push a stick axis (index into roll, pitch, yaw rate, climb) in a direction (±1).
    Axis(usize, f32),
    /// An axis key was released (kitty protocol only).
    Release(usize),
    /// Level and hover.
    Hover,
    /// Place a new waypoint.
    Waypoint,
    /// Switch to teleop.
    Teleop,
    /// Switch to PID.
    Pid,
    /// Switch to MPC.
    Mpc,
    /// Learn a model from everything flown in the session so far.
    Learn,
    /// Pause or resume.
    Pause,
    /// One control step while paused.
    Step,
    /// Faster.
    Faster,
    /// Slower.
    Slower,
    /// Start a new episode.
    Reset,
    /// Seek back (replay).
    SeekBack,
    /// Seek forward (replay).
    SeekForward,
    /// To the start (replay).
    Home,
    /// To the end (replay).
    End,
    /// Choose the drone `f` fails.
    Select(usize),
    /// Fail the chosen drone now (power loss), recorded as an operator input.
    Fail,
    /// Quit.
    Quit,
}

/// The action of a live-mode key event.
pub fn live_action(key: &KeyEvent) -> Option<KeyAction> {
    let axis = |c: KeyCode| -> Option<(usize, f32)> {
        Some(match c {
            KeyCode::Char('a') => (0, -1.0),
            KeyCode::Char('d') => (0, 1.0),
            KeyCode::Char('w') => (1, 1.0),
            KeyCode::Char('s') => (1, -1.0),
            KeyCode::Left => (2, 1.0),
            KeyCode::Right => (2, -1.0),
            KeyCode::Up => (3, 1.0),
            KeyCode::Down => (3, -1.0),
            _ => return None,
        })
    };
    if let Some((i, dir)) = axis(key.code) {
        return Some(if key.kind == KeyEventKind::Release {
            KeyAction::Release(i)
        } else {
            KeyAction::Axis(i, dir)
        });
    }
    if key.kind == KeyEventKind::Release {
        return None;
    }
    if key.modifiers.contains(KeyModifiers::CONTROL) && key.code == KeyCode::Char('c') {
        return Some(KeyAction::Quit);
    }
    Some(match key.code {
        KeyCode::Char(' ') => KeyAction::Hover,
        KeyCode::Char('g') => KeyAction::Waypoint,
        KeyCode::Char('t') => KeyAction::Teleop,
        KeyCode::Char('c') => KeyAction::Pid,
        KeyCode::Char('m') => KeyAction::Mpc,
        KeyCode::Char('l') => KeyAction::Learn,
        KeyCode::Char('p') => KeyAction::Pause,
        KeyCode::Char('.') => KeyAction::Step,
        KeyCode::Char('+') | KeyCode::Char('=') => KeyAction::Faster,
        KeyCode::Char('-') => KeyAction::Slower,
        KeyCode::Char('n') => KeyAction::Reset,
        KeyCode::Char('f') => KeyAction::Fail,
        KeyCode::Char(c @ '0'..='9') => KeyAction::Select(c as usize - '0' as usize),
        KeyCode::Char('q') | KeyCode::Esc => KeyAction::Quit,
        _ => return None,
    })
}

/// The action of a replay-mode key event.
pub fn replay_action(key: &KeyEvent) -> Option<KeyAction> {
    if key.kind == KeyEventKind::Release {
        return None;
    }
    if key.modifiers.contains(KeyModifiers::CONTROL) && key.code == KeyCode::Char('c') {
        return Some(KeyAction::Quit);
    }
    Some(match key.code {
        KeyCode::Char(' ') | KeyCode::Char('p') => KeyAction::Pause,
        KeyCode::Char('.') => KeyAction::Step,
        KeyCode::Char('+') | KeyCode::Char('=') => KeyAction::Faster,
        KeyCode::Char('-') => KeyAction::Slower,
        KeyCode::Left => KeyAction::SeekBack,
        KeyCode::Right => KeyAction::SeekForward,
        KeyCode::Home => KeyAction::Home,
        KeyCode::End => KeyAction::End,
        KeyCode::Char('q') | KeyCode::Esc => KeyAction::Quit,
        _ => return None,
    })
}

/// The operator's stick axes, advanced once per control step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TeleopAxes {
    value: [f32; AXES],
    last_event_step: [Option<u64>; AXES],
    held: [bool; AXES],
    /// Whether the terminal reports key releases (kitty protocol).
    pub releases_reported: bool,
    sent: [f32; AXES],
}

impl TeleopAxes {
    /// The axes now.
    pub fn values(&self) -> [f32; AXES] {
        self.value
    }

    /// A key pushed axis `i` in direction `dir` at control step `step`.
    pub fn press(&mut self, i: usize, dir: f32, step: u64) {
        self.value[i] = dir * AXIS_DEFLECTION[i];
        self.last_event_step[i] = Some(step);
        self.held[i] = self.releases_reported;
    }

    /// The key of axis `i` was released.
    pub fn release(&mut self, i: usize) {
        self.held[i] = false;
        self.last_event_step[i] = None;
    }

    /// All axes centred.
    pub fn centre(&mut self) {
        *self = TeleopAxes {
            releases_reported: self.releases_reported,
            ..TeleopAxes::default()
        };
    }

    /// Advances to control step `step`: axes without a recent key event decay. Returns the input
    /// to record when the axes changed since the last one sent.
    pub fn tick(&mut self, step: u64) -> Option<OperatorInput> {
        for i in 0..AXES {
            let recent =
                self.last_event_step[i].is_some_and(|s| step.saturating_sub(s) < HOLD_STEPS);
            if !self.held[i] && !recent {
                self.value[i] *= DECAY_PER_STEP;
                if self.value[i].abs() < 0.02 {
                    self.value[i] = 0.0;
                }
            }
        }
        if self.value == self.sent {
            return None;
        }
        self.sent = self.value;
        let [roll, pitch, yaw_rate, climb] = self.value.map(|v| v as f64);
        Some(OperatorInput::Sticks {
            roll,
            pitch,
            yaw_rate,
            climb,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_hold_then_decay_to_zero_without_repeats() {
        let mut axes = TeleopAxes::default();
        axes.press(1, 1.0, 10);
        assert!(matches!(axes.tick(10), Some(OperatorInput::Sticks { pitch, .. }) if pitch > 0.3));
        assert_eq!(axes.tick(11), None, "held: nothing new to send");
        let mut last = axes.values()[1];
        for step in 13..40 {
            axes.tick(step);
            assert!(axes.values()[1] <= last);
            last = axes.values()[1];
        }
        assert_eq!(axes.values()[1], 0.0);
    }

    #[test]
    fn with_release_events_axes_hold_until_release() {
        let mut axes = TeleopAxes {
            releases_reported: true,
            ..TeleopAxes::default()
        };
        axes.press(0, -1.0, 0);
        for step in 0..50 {
            axes.tick(step);
        }
        assert_eq!(axes.values()[0], -AXIS_DEFLECTION[0]);
        axes.release(0);
        for step in 50..80 {
            axes.tick(step);
        }
        assert_eq!(axes.values()[0], 0.0);
    }
}

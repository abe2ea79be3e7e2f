//! Keyboard driving in the terminal (crossterm, raw mode).
//!
//! Terminals report key presses but, in general, not releases, so the keys
//! move the stick in steps and it stays where it was put. The deadman is
//! held only while space is: where the terminal reports releases (the kitty
//! keyboard protocol) until it is released, elsewhere for
//! [`DEADMAN_HOLD_S`] after each press or auto-repeat, which covers the
//! repeat delay of common terminals. Let go of space and the robot brakes.
//!
//! | key | does |
//! |---|---|
//! | ↑ / w, ↓ / s | stick forward / back by a quarter |
//! | ← / a, → / d | stick left / right by a quarter (turns the robot) |
//! | c | centre the stick |
//! | space (hold) | the deadman: the robot moves only while it is held |
//! | e | e-stop (latches); r resets it |
//! | q, Esc, Ctrl-C | quit (the robot brakes to a stop) |

use std::io::IsTerminal;
use std::time::Duration;

use crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use nalgebra::Vector2;

use crate::input::{Action, InputError, InputSource, Sample, Stick, View};

/// One key press's step of the stick.
pub const STEP: f64 = 0.25;

/// Without release events, how long one press or auto-repeat of space
/// holds the deadman (s): longer than the repeat delay of common terminals
/// (250–660 ms), so holding space holds it.
pub const DEADMAN_HOLD_S: f64 = 0.7;

/// The stick and the deadman as the keys have set them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KeyState {
    /// The stick; its `deadman` is unused, see [`KeyState::stick_at`].
    pub stick: Stick,
    /// The terminal reports key releases.
    pub releases: bool,
    /// Space is down (with release events).
    held: bool,
    /// The deadman holds until then (without release events).
    held_until_s: f64,
}

impl KeyState {
    /// The stick and deadman at `now_s`.
    pub fn stick_at(&self, now_s: f64) -> Stick {
        Stick {
            deadman: if self.releases {
                self.held
            } else {
                now_s < self.held_until_s
            },
            ..self.stick
        }
    }

    /// Applies one key event at `now_s`; returns the action it asks for.
    pub fn key(&mut self, code: KeyCode, modifiers: KeyModifiers, kind: KeyEventKind, now_s: f64) -> Option<Action> {
        if code == KeyCode::Char(' ') {
            match kind {
                KeyEventKind::Release => self.held = false,
                _ => {
                    self.held = true;
                    self.held_until_s = now_s + DEADMAN_HOLD_S;
                }
            }
            return None;
        }
        if kind == KeyEventKind::Release {
            return None;
        }
        self.press(code, modifiers)
    }

    /// Applies one press of a key other than space.
    fn press(&mut self, code: KeyCode, modifiers: KeyModifiers) -> Option<Action> {
        let nudge = |v: &mut f64, by: f64| *v = (*v + by).clamp(-1.0, 1.0);
        let x = &mut self.stick.x_m;
        match code {
            KeyCode::Char('c') if modifiers.contains(KeyModifiers::CONTROL) => return Some(Action::Quit),
            KeyCode::Up | KeyCode::Char('w') => nudge(&mut x.x, STEP),
            KeyCode::Down | KeyCode::Char('s') => nudge(&mut x.x, -STEP),
            KeyCode::Left | KeyCode::Char('a') => nudge(&mut x.y, STEP),
            KeyCode::Right | KeyCode::Char('d') => nudge(&mut x.y, -STEP),
            KeyCode::Char('c') => *x = Vector2::zeros(),
            KeyCode::Char('e') => return Some(Action::EStop),
            KeyCode::Char('r') => return Some(Action::ResetEStop),
            KeyCode::Char('q') | KeyCode::Esc => return Some(Action::Quit),
            _ => {}
        }
        None
    }
}

/// The terminal in raw mode while driving; restored when dropped.
pub struct KeyboardInput {
    keys: KeyState,
}

fn enhance(on: bool) -> std::io::Result<()> {
    use crossterm::event::{KeyboardEnhancementFlags, PopKeyboardEnhancementFlags, PushKeyboardEnhancementFlags};
    let mut out = std::io::stdout();
    if on {
        crossterm::execute!(
            out,
            PushKeyboardEnhancementFlags(KeyboardEnhancementFlags::REPORT_EVENT_TYPES)
        )
    } else {
        crossterm::execute!(out, PopKeyboardEnhancementFlags)
    }
}

impl KeyboardInput {
    /// Puts the terminal in raw mode, or says why it cannot.
    pub fn new() -> Result<KeyboardInput, InputError> {
        if !std::io::stdin().is_terminal() {
            return Err(InputError::NoTerminal("standard input is not a terminal".into()));
        }
        crossterm::terminal::enable_raw_mode().map_err(|e| InputError::NoTerminal(e.to_string()))?;
        let releases =
            matches!(crossterm::terminal::supports_keyboard_enhancement(), Ok(true)) && enhance(true).is_ok();
        Ok(KeyboardInput {
            keys: KeyState {
                releases,
                ..KeyState::default()
            },
        })
    }
}

impl Drop for KeyboardInput {
    fn drop(&mut self) {
        if self.keys.releases {
            let _ = enhance(false);
        }
        let _ = crossterm::terminal::disable_raw_mode();
    }
}

impl InputSource for KeyboardInput {
    fn describe(&self) -> String {
        "keyboard (arrows/WASD move the stick, hold space = deadman, e = e-stop, r = reset, q = quit)".into()
    }

    fn sample(&mut self, now_s: f64, _view: &View) -> Sample {
        let mut actions = Vec::new();
        while let Ok(true) = event::poll(Duration::ZERO) {
            match event::read() {
                Ok(Event::Key(KeyEvent {
                    code, modifiers, kind, ..
                })) => actions.extend(self.keys.key(code, modifiers, kind, now_s)),
                Ok(_) => {}
                Err(_) => {
                    actions.push(Action::Quit);
                    break;
                }
            }
        }
        Sample {
            stick: self.keys.stick_at(now_s),
            actions,
            finished: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PRESS: KeyEventKind = KeyEventKind::Press;

    #[test]
    fn keys_step_the_stick_within_its_range() {
        let mut k = KeyState::default();
        for _ in 0..6 {
            k.key(KeyCode::Up, KeyModifiers::NONE, PRESS, 0.0);
        }
        k.key(KeyCode::Char('d'), KeyModifiers::NONE, PRESS, 0.0);
        assert_eq!(k.stick_at(0.0).x_m, Vector2::new(1.0, -0.25));
        k.key(KeyCode::Char('c'), KeyModifiers::NONE, PRESS, 0.0);
        assert_eq!(k.stick_at(0.0).x_m, Vector2::zeros());
        assert_eq!(
            k.key(KeyCode::Char('e'), KeyModifiers::NONE, PRESS, 0.0),
            Some(Action::EStop)
        );
        assert_eq!(
            k.key(KeyCode::Char('c'), KeyModifiers::CONTROL, PRESS, 0.0),
            Some(Action::Quit)
        );
        assert_eq!(k.key(KeyCode::Esc, KeyModifiers::NONE, PRESS, 0.0), Some(Action::Quit));
        assert_eq!(k.key(KeyCode::Up, KeyModifiers::NONE, KeyEventKind::Release, 0.0), None);
    }

    #[test]
    fn without_release_events_the_deadman_lapses_unless_space_repeats() {
        let mut k = KeyState::default();
        assert!(!k.stick_at(0.0).deadman);
        k.key(KeyCode::Char(' '), KeyModifiers::NONE, PRESS, 1.0);
        assert!(k.stick_at(1.0).deadman && k.stick_at(1.0 + DEADMAN_HOLD_S - 0.01).deadman);
        // Auto-repeat keeps it held.
        k.key(KeyCode::Char(' '), KeyModifiers::NONE, KeyEventKind::Repeat, 1.5);
        assert!(k.stick_at(2.1).deadman);
        // Let go: it lapses, the robot brakes.
        assert!(!k.stick_at(1.5 + DEADMAN_HOLD_S + 0.01).deadman);
    }

    #[test]
    fn with_release_events_the_deadman_is_held_until_released() {
        let mut k = KeyState {
            releases: true,
            ..KeyState::default()
        };
        k.key(KeyCode::Char(' '), KeyModifiers::NONE, PRESS, 1.0);
        assert!(k.stick_at(60.0).deadman);
        k.key(KeyCode::Char(' '), KeyModifiers::NONE, KeyEventKind::Release, 61.0);
        assert!(!k.stick_at(61.0).deadman);
    }
}

//! Keyboard driving in the terminal (crossterm, raw mode).
//!
//! Terminals report key presses but, in general, not releases, so the keys
//! move the stick in steps and it stays where it was put:
//!
//! | key | does |
//! |---|---|
//! | ↑ / w, ↓ / s | stick forward / back by a quarter |
//! | ← / a, → / d | stick left / right by a quarter (turns the robot) |
//! | c | centre the stick |
//! | space | hold / release the deadman (the robot moves only while held) |
//! | e | e-stop (latches); r resets it |
//! | q, Esc, Ctrl-C | quit (the robot brakes to a stop) |

use std::io::IsTerminal;
use std::time::Duration;

use crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use nalgebra::{Isometry2, Vector2};

use crate::input::{Action, InputError, InputSource, Sample, Stick};

/// One key press's step of the stick.
pub const STEP: f64 = 0.25;

/// The stick as the keys have set it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KeyState {
    /// The stick.
    pub stick: Stick,
}

impl KeyState {
    /// Applies one key press; returns the action it asks for, if any.
    pub fn press(&mut self, code: KeyCode, modifiers: KeyModifiers) -> Option<Action> {
        let nudge = |v: &mut f64, by: f64| *v = (*v + by).clamp(-1.0, 1.0);
        let x = &mut self.stick.x_m;
        match code {
            KeyCode::Char('c') if modifiers.contains(KeyModifiers::CONTROL) => return Some(Action::Quit),
            KeyCode::Up | KeyCode::Char('w') => nudge(&mut x.x, STEP),
            KeyCode::Down | KeyCode::Char('s') => nudge(&mut x.x, -STEP),
            KeyCode::Left | KeyCode::Char('a') => nudge(&mut x.y, STEP),
            KeyCode::Right | KeyCode::Char('d') => nudge(&mut x.y, -STEP),
            KeyCode::Char('c') => *x = Vector2::zeros(),
            KeyCode::Char(' ') => self.stick.deadman = !self.stick.deadman,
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

impl KeyboardInput {
    /// Puts the terminal in raw mode, or says why it cannot.
    pub fn new() -> Result<KeyboardInput, InputError> {
        if !std::io::stdin().is_terminal() {
            return Err(InputError::NoTerminal("standard input is not a terminal".into()));
        }
        crossterm::terminal::enable_raw_mode().map_err(|e| InputError::NoTerminal(e.to_string()))?;
        Ok(KeyboardInput {
            keys: KeyState::default(),
        })
    }
}

impl Drop for KeyboardInput {
    fn drop(&mut self) {
        let _ = crossterm::terminal::disable_raw_mode();
    }
}

impl InputSource for KeyboardInput {
    fn describe(&self) -> String {
        "keyboard (arrows/WASD move the stick, space = deadman, e = e-stop, r = reset, q = quit)".into()
    }

    fn sample(&mut self, _now_s: f64, _pose: Option<&Isometry2<f64>>, _k_m: f64) -> Sample {
        let mut actions = Vec::new();
        while let Ok(true) = event::poll(Duration::ZERO) {
            match event::read() {
                Ok(Event::Key(KeyEvent {
                    code, modifiers, kind, ..
                })) if kind != KeyEventKind::Release => {
                    actions.extend(self.keys.press(code, modifiers));
                }
                Ok(_) => {}
                Err(_) => {
                    actions.push(Action::Quit);
                    break;
                }
            }
        }
        Sample {
            stick: self.keys.stick,
            actions,
            finished: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_step_the_stick_within_its_range() {
        let mut k = KeyState::default();
        for _ in 0..6 {
            k.press(KeyCode::Up, KeyModifiers::NONE);
        }
        k.press(KeyCode::Char('d'), KeyModifiers::NONE);
        assert_eq!(k.stick.x_m, Vector2::new(1.0, -0.25));
        assert!(!k.stick.deadman);
        k.press(KeyCode::Char(' '), KeyModifiers::NONE);
        assert!(k.stick.deadman);
        k.press(KeyCode::Char('c'), KeyModifiers::NONE);
        assert_eq!(k.stick.x_m, Vector2::zeros());
        assert_eq!(k.press(KeyCode::Char('e'), KeyModifiers::NONE), Some(Action::EStop));
        assert_eq!(k.press(KeyCode::Char('c'), KeyModifiers::CONTROL), Some(Action::Quit));
        assert_eq!(k.press(KeyCode::Esc, KeyModifiers::NONE), Some(Action::Quit));
    }
}

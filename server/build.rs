//! Rebuild when a migration changes: `sqlx::migrate!` embeds `../migrations/sqlite` and
//! `../migrations/postgres` (cargo scans the directory recursively).
fn main() {
    println!("cargo:rerun-if-changed=../migrations");
}

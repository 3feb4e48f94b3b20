//! The seeded therapy tasks (see `migrations/sqlite/0001_clinic.sql`).

use super::{Db, Pool};

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct Task {
    pub id: i64,
    pub code: String,
    pub name: String,
    pub dof: i64,
    /// JSON array of axis names.
    pub axes: String,
    pub zero_master_joint_rad: String,
    pub zero_slave_joint_rad: String,
    pub max_joint_speed_rad_s: f64,
    pub max_joint_accel_rad_s2: f64,
    pub max_hand_force_n: f64,
    pub max_excursion_m: f64,
}

impl Task {
    /// The axis names, in order.
    pub fn axis_names(&self) -> Vec<String> {
        serde_json::from_str(&self.axes).unwrap_or_default()
    }
}

pub async fn by_code(db: &Db, code: &str) -> sqlx::Result<Option<Task>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Task,
        r#"SELECT id AS "id!", code, name, dof, axes, zero_master_joint_rad, zero_slave_joint_rad, max_joint_speed_rad_s, max_joint_accel_rad_s2, max_hand_force_n, max_excursion_m FROM tasks WHERE code = ?"#,
        code
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Task>(
        "SELECT id AS id, code, name, dof, axes, zero_master_joint_rad, zero_slave_joint_rad, max_joint_speed_rad_s, max_joint_accel_rad_s2, max_hand_force_n, max_excursion_m FROM tasks WHERE code = $1",
    )
    .bind(code)
    .fetch_optional(db)
    .await,
    }
}

pub async fn by_id(db: &Db, id: i64) -> sqlx::Result<Option<Task>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Task,
        r#"SELECT id AS "id!", code, name, dof, axes, zero_master_joint_rad, zero_slave_joint_rad, max_joint_speed_rad_s, max_joint_accel_rad_s2, max_hand_force_n, max_excursion_m FROM tasks WHERE id = ?"#,
        id
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Task>(
        "SELECT id AS id, code, name, dof, axes, zero_master_joint_rad, zero_slave_joint_rad, max_joint_speed_rad_s, max_joint_accel_rad_s2, max_hand_force_n, max_excursion_m FROM tasks WHERE id = $1",
    )
    .bind(id)
    .fetch_optional(db)
    .await,
    }
}

pub async fn all(db: &Db) -> sqlx::Result<Vec<Task>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Task,
        r#"SELECT id AS "id!", code, name, dof, axes, zero_master_joint_rad, zero_slave_joint_rad, max_joint_speed_rad_s, max_joint_accel_rad_s2, max_hand_force_n, max_excursion_m FROM tasks ORDER BY id"#
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Task>(
        "SELECT id AS id, code, name, dof, axes, zero_master_joint_rad, zero_slave_joint_rad, max_joint_speed_rad_s, max_joint_accel_rad_s2, max_hand_force_n, max_excursion_m FROM tasks ORDER BY id",
    )
    .fetch_all(db)
    .await,
    }
}

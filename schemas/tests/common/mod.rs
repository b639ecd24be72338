//! Sample rows of every topic, with time-zero rows and edge values.
#![allow(dead_code, clippy::unwrap_used)]

use waam_schemas::rows::*;

pub fn joint(t: i64) -> JointState {
    JointState {
        t_ns: t,
        seq: t as u32,
        controller_clock_ms: t / 1_000_000,
        r1_rad: vec![0.1, -0.2, 0.3, -0.4, 0.5, -3.6],
        r2_rad: vec![0.0; 6],
        s1_rad: vec![-1.658, 1267.75],
        status_flags: 0x808,
        job_line: 12,
        job_step: 3,
    }
}

pub fn weld(t: i64) -> WeldState {
    WeldState {
        t_ns: t,
        status_bits: 0b10_1111,
        error_code: 0,
        warning_code: 7,
        voltage_v: 13.9,
        current_a: 121.5,
        wire_speed_m_per_min: 2.794,
        motor_current_a: 1.1,
        energy_kj: 0.5,
        wire_position_mm: 1234.5,
    }
}

pub fn ir(t: i64, w: u16, h: u16) -> IrFrame {
    IrFrame {
        t_ns: t,
        seq: 9,
        width: w,
        height: h,
        format: "counts_u16".into(),
        counts: (0..(w as usize * h as usize)).map(|i| (i * 7 % 65536) as u16).collect(),
        world_from_camera_translation_mm: vec![1.0, 2.0, 3.0],
        world_from_camera_rotation_wxyz: vec![1.0, 0.0, 0.0, 0.0],
    }
}

/// Three batches of each: one with a time-zero row, one empty, one ordinary.
pub fn run_config() -> Vec<Vec<RunConfig>> {
    let r = |t| RunConfig {
        t_ns: t,
        run_id: "20261212T052600Z-blade-ER4043-a1b2".into(),
        cell_toml: waam_schemas::config::REFERENCE_CELL_TOML.into(),
        materials_toml: "[materials]".into(),
        part: "blade".into(),
        material: "ER4043".into(),
        waam_version: "0.1.0".into(),
        stages: vec![StageVersion {
            name: "slice".into(),
            version: "1".into(),
            config_hash: "ab".into(),
        }],
    };
    vec![vec![r(0)], vec![], vec![r(5)]]
}

pub fn run_event() -> Vec<Vec<RunEvent>> {
    let e = |t, kind| RunEvent {
        t_ns: t,
        kind,
        source: "recorder".into(),
        message: "m".into(),
        ..Default::default()
    };
    let gap = RunEvent {
        t_ns: 9,
        kind: RunEventKind::Gap,
        source: "log_writer".into(),
        layer: None,
        topic: Some("/ir/frame".into()),
        dropped_messages: Some(3),
        gap_start_ns: Some(9),
        gap_end_ns: Some(12),
        message: "dropped".into(),
    };
    vec![
        vec![e(0, RunEventKind::Start)],
        vec![],
        RunEventKind::ALL
            .iter()
            .enumerate()
            .map(|(i, k)| RunEvent { layer: Some(i as i32), ..e(i as i64 + 1, *k) })
            .collect(),
        vec![gap],
    ]
}

pub fn clock_sync() -> Vec<Vec<ClockSync>> {
    let c = |t| ClockSync {
        t_ns: t,
        device: "controller".into(),
        domain: "controller".into(),
        offset_ns: -5,
        drift_ppm: 12.5,
        error_ns: 300,
    };
    vec![vec![c(0)], vec![], vec![c(1_000_000_000), c(2_000_000_000)]]
}

pub fn controller_job() -> Vec<Vec<ControllerJob>> {
    let program = "/JOB\n//NAME AAA\nNOP\nEND\n".to_string();
    let j = |t| ControllerJob {
        t_ns: t,
        controller: "dx200".into(),
        dialect: "inform".into(),
        job_name: "AAA".into(),
        sha256: ControllerJob::program_sha256(&program),
        program: program.clone(),
    };
    vec![vec![j(0)], vec![], vec![j(3)]]
}

pub fn controller_status() -> Vec<Vec<ControllerStatus>> {
    let s = |t, running| ControllerStatus {
        t_ns: t,
        controller: "dx200".into(),
        running,
        servo_on: true,
        hold: false,
        alarm: !running,
        alarm_code: if running { None } else { Some(4100) },
        job_name: Some("AAA".into()),
        job_line: 4,
        job_step: 2,
    };
    vec![vec![s(0, true)], vec![], vec![s(1, false)]]
}

pub fn joint_state() -> Vec<Vec<JointState>> {
    vec![vec![joint(0)], vec![], (1..26).map(|i| joint(i * 4_000_000)).collect()]
}

pub fn weld_command() -> Vec<Vec<WeldCommand>> {
    let c = |t| WeldCommand {
        t_ns: t,
        control_bits: 0b11,
        mode: 2,
        job: 211,
        program: 0,
        feed_cmd_m_per_min: 2.794,
        speed_cmd_cm_per_min: 54.0,
    };
    vec![vec![c(0)], vec![], vec![c(7)]]
}

pub fn weld_state() -> Vec<Vec<WeldState>> {
    vec![vec![weld(0)], vec![], (1..11).map(|i| weld(i * 10_000_000)).collect()]
}

pub fn ir_frame() -> Vec<Vec<IrFrame>> {
    vec![vec![ir(0, 320, 240)], vec![], vec![ir(33_000_000, 4, 3), ir(66_000_000, 0, 0)]]
}

pub fn audio_chunk() -> Vec<Vec<AudioChunk>> {
    let a = |t, first: u64| AudioChunk {
        t_ns: t,
        first_sample: first,
        sample_rate_hz: 44100.0,
        samples: (0..441).map(|i| (i as f32 * 0.01).sin()).collect(),
    };
    vec![
        vec![a(0, 0)],
        vec![],
        vec![a(10_000_000, 441), AudioChunk { samples: vec![], ..a(20_000_000, 882) }],
    ]
}

pub fn current_samples() -> Vec<Vec<CurrentSample>> {
    vec![
        vec![CurrentSample { t_ns: 0, current_a: 0.0 }],
        vec![],
        (1..101)
            .map(|i| CurrentSample { t_ns: i * 1_000_000, current_a: 100.0 + i as f32 })
            .collect(),
    ]
}

pub fn mocap_markers() -> Vec<Vec<MocapFrame>> {
    let f = |t, frame| MocapFrame {
        t_ns: t,
        frame,
        bodies: vec![
            MocapBody {
                name: "r1_base".into(),
                translation_mm: vec![0.0, 1.0, 2.0],
                rotation_wxyz: vec![1.0, 0.0, 0.0, 0.0],
                markers_mm: vec![1.0; 9],
                residual_mm: 0.1,
            },
            MocapBody {
                name: "r1_tool".into(),
                translation_mm: vec![3.0, 4.0, 5.0],
                rotation_wxyz: vec![0.0, 1.0, 0.0, 0.0],
                markers_mm: vec![],
                residual_mm: 0.0,
            },
        ],
    };
    vec![
        vec![f(0, 0)],
        vec![],
        vec![f(4_166_667, 1), MocapFrame { bodies: vec![], ..f(8_333_333, 2) }],
    ]
}

pub fn laser_profile() -> Vec<Vec<LaserProfile>> {
    let p = |t, n: usize| LaserProfile {
        t_ns: t,
        seq: 1,
        x_mm: (0..n).map(|i| i as f32 * 0.1).collect(),
        z_mm: (0..n).map(|i| 100.0 - i as f32 * 0.01).collect(),
        intensity: (0..n).map(|i| i as u16).collect(),
    };
    vec![vec![p(0, 1024)], vec![], vec![p(7_142_857, 3)]]
}

pub fn scan_frame() -> Vec<Vec<ScanFrame>> {
    let s = |t| ScanFrame {
        t_ns: t,
        seq: 2,
        points_mm: vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        triangles: vec![0, 1, 2],
        world_from_scanner_translation_mm: vec![10.0, 0.0, 500.0],
        world_from_scanner_rotation_wxyz: vec![1.0, 0.0, 0.0, 0.0],
    };
    vec![vec![s(0)], vec![], vec![s(142_857_143)]]
}

pub fn slice_points() -> Vec<Vec<SlicePoint>> {
    let p = |layer: u32, index: u32| SlicePoint {
        t_ns: 0,
        layer,
        segment: index % 2,
        index,
        closed: layer == 0,
        x_mm: 13.16 + f64::from(index),
        y_mm: -0.5,
        z_mm: 0.1 * f64::from(layer),
        nx: 1.0,
        ny: 0.0,
        nz: -0.1,
        tx: 0.0,
        ty: -1.0,
        tz: 0.0,
        ax: 0.1,
        ay: 0.0,
        az: 1.0,
        height_mm: 0.1 * f64::from(layer),
    };
    vec![vec![p(0, 0), p(0, 1)], vec![], vec![p(2, 0), p(2, 1), p(2, 2)]]
}

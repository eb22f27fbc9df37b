//! Recorded work: a `Dispatch` is one shader invocation with its bind group, made once at
//! load; a `Schedule` is a frame's ordered list of them, encoded into one compute pass of
//! one command encoder per frame. With timestamp queries the schedule can also be run
//! with one pass per dispatch and a timestamp pair around each (benchmarks only).

use super::registry::Shader;
use super::GpuContext;
use crate::error::{Error, Result};

#[derive(Debug, Clone)]
pub struct Dispatch {
    pub label: String,
    pub shader: Shader,
    pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
    pub workgroups: [u32; 3],
    /// Floating-point operations of one run (2 per multiply-add; 0 where not counted), for
    /// the GFLOP/s figures of `deepavo bench`.
    pub flops: u64,
}

impl Dispatch {
    pub(crate) fn new(
        label: &str,
        shader: Shader,
        pipeline: wgpu::ComputePipeline,
        bind_group: wgpu::BindGroup,
        workgroups: [u32; 3],
    ) -> Self {
        Dispatch { label: label.to_string(), shader, pipeline, bind_group, workgroups, flops: 0 }
    }

    pub(crate) fn with_flops(mut self, flops: u64) -> Self {
        self.flops = flops;
        self
    }

    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind_group, &[]);
        let [x, y, z] = self.workgroups;
        pass.dispatch_workgroups(x, y, z);
    }
}

/// An ordered list of dispatches; later ones may read what earlier ones wrote (wgpu
/// inserts the barriers between dispatches of one pass).
#[derive(Debug, Default, Clone)]
pub struct Schedule {
    /// Buffers zeroed at the start of every run (iterative solvers' state).
    pub clears: Vec<wgpu::Buffer>,
    pub dispatches: Vec<Dispatch>,
}

impl Schedule {
    pub fn new() -> Self {
        Schedule::default()
    }
    pub fn push(&mut self, d: Dispatch) {
        self.dispatches.push(d);
    }
    pub fn extend(&mut self, other: Schedule) {
        self.clears.extend(other.clears);
        self.dispatches.extend(other.dispatches);
    }
    /// Zeroes `tensor` at the start of every run of this schedule.
    pub fn clear_each_run(&mut self, tensor: &super::GpuTensor) {
        self.clears.push(tensor.buffer.clone());
    }
    fn encode_clears(&self, encoder: &mut wgpu::CommandEncoder) {
        for b in &self.clears {
            encoder.clear_buffer(b, 0, None);
        }
    }
    pub fn len(&self) -> usize {
        self.dispatches.len()
    }
    pub fn is_empty(&self) -> bool {
        self.dispatches.is_empty()
    }

    /// Encodes every dispatch into one compute pass of `encoder`.
    pub fn encode(&self, encoder: &mut wgpu::CommandEncoder) {
        self.encode_clears(encoder);
        let mut pass =
            encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("frame"), timestamp_writes: None });
        for d in &self.dispatches {
            d.encode(&mut pass);
        }
    }

    /// One encoder, one submit, and wait (tests and one-off runs).
    pub fn run(&self, ctx: &GpuContext) -> Result<()> {
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        self.encode(&mut encoder);
        ctx.queue.submit([encoder.finish()]);
        ctx.wait()
    }
}

/// Per-dispatch GPU timing via timestamp queries (one pass per dispatch so only the
/// TIMESTAMP_QUERY feature is needed). Created once, reused every timed frame.
pub struct Profiler {
    query_set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    readback: wgpu::Buffer,
    count: u32,
    period_ns: f32,
}

impl Profiler {
    /// None where the adapter has no timestamp queries.
    pub fn new(ctx: &GpuContext, dispatches: usize) -> Option<Self> {
        if !ctx.features.timestamp_query || dispatches == 0 {
            return None;
        }
        let count = (2 * dispatches).min(4096) as u32;
        let query_set = ctx.device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("profiler"),
            ty: wgpu::QueryType::Timestamp,
            count,
        });
        let bytes = count as u64 * 8;
        let resolve = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("profiler resolve"),
            size: bytes,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let readback = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("profiler readback"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ctx.note_allocation(2 * bytes);
        Some(Profiler { query_set, resolve, readback, count, period_ns: ctx.queue.get_timestamp_period() })
    }

    /// Runs `schedule` with a timestamp pair around each dispatch; returns nanoseconds per
    /// dispatch (in schedule order).
    pub fn run(&self, ctx: &GpuContext, schedule: &Schedule) -> Result<Vec<f64>> {
        let n = schedule.len().min(self.count as usize / 2);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        schedule.encode_clears(&mut encoder);
        for (i, d) in schedule.dispatches.iter().enumerate() {
            let timestamp_writes = (i < n).then(|| wgpu::ComputePassTimestampWrites {
                query_set: &self.query_set,
                beginning_of_pass_write_index: Some(2 * i as u32),
                end_of_pass_write_index: Some(2 * i as u32 + 1),
            });
            let mut pass =
                encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(&d.label), timestamp_writes });
            d.encode(&mut pass);
        }
        encoder.resolve_query_set(&self.query_set, 0..2 * n as u32, &self.resolve, 0);
        encoder.copy_buffer_to_buffer(&self.resolve, 0, &self.readback, 0, (2 * n * 8) as u64);
        ctx.queue.submit([encoder.finish()]);
        let bytes = read_mapped_raw(ctx, &self.readback, (2 * n * 8) as u64)?;
        let ticks: &[u64] = bytemuck::cast_slice(&bytes);
        Ok((0..n).map(|i| ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * self.period_ns as f64).collect())
    }
}

pub(crate) fn read_mapped_raw(ctx: &GpuContext, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>> {
    let slice = buffer.slice(0..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait()?;
    rx.recv()
        .map_err(|_| Error::Gpu("buffer map callback never ran".into()))?
        .map_err(|e| Error::Gpu(format!("buffer map failed: {e}")))?;
    let data = slice.get_mapped_range().map_err(|e| Error::Gpu(format!("mapped range: {e}")))?.to_vec();
    buffer.unmap();
    Ok(data)
}

/// Maps a MAP_READ buffer (after the copy into it was submitted) and returns its floats.
pub(crate) fn read_mapped(ctx: &GpuContext, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<f32>> {
    let raw = read_mapped_raw(ctx, buffer, bytes)?;
    Ok(bytemuck::pod_collect_to_vec(&raw))
}

/// A small persistent staging buffer for the few result floats read back per frame.
#[derive(Debug)]
pub struct Readback {
    buffer: wgpu::Buffer,
    len: usize,
}

impl Readback {
    pub fn new(ctx: &GpuContext, len: usize) -> Self {
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("result readback"),
            size: (len.max(1) * 4) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ctx.note_allocation(buffer.size());
        Readback { buffer, len }
    }

    /// Records the copy of `src` (exactly `len` floats) into the staging buffer.
    pub fn copy_from(&self, encoder: &mut wgpu::CommandEncoder, src: super::View<'_>) {
        debug_assert!(src.len >= self.len);
        encoder.copy_buffer_to_buffer(
            &src.tensor.buffer,
            (src.offset * 4) as u64,
            &self.buffer,
            0,
            (self.len * 4) as u64,
        );
    }

    /// Waits for the submitted frame and returns the floats.
    pub fn read(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
        read_mapped(ctx, &self.buffer, (self.len * 4) as u64)
    }
}

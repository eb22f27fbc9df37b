//! Typed storage buffers: an f32 buffer with a shape, and views into element ranges of it
//! (a channel range of a CHW map, a slice of a concatenated feature vector).

use wgpu::util::DeviceExt;

use super::GpuContext;
use crate::error::{Error, Result};
use crate::layers::Shape3;

/// An f32 storage buffer with its logical shape.
#[derive(Debug, Clone)]
pub struct GpuTensor {
    pub buffer: wgpu::Buffer,
    pub shape: Vec<usize>,
    len: usize,
}

const USAGE: wgpu::BufferUsages =
    wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_DST).union(wgpu::BufferUsages::COPY_SRC);

impl GpuTensor {
    /// A zero-filled tensor.
    pub fn zeros(ctx: &GpuContext, shape: &[usize], label: &str) -> Result<Self> {
        let len: usize = shape.iter().product();
        check_size(ctx, len * 4, label)?;
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (len.max(4) * 4) as u64,
            usage: USAGE,
            mapped_at_creation: false,
        });
        ctx.note_allocation(buffer.size());
        Ok(GpuTensor { buffer, shape: shape.to_vec(), len })
    }

    /// A tensor holding `data`.
    pub fn from_slice(ctx: &GpuContext, data: &[f32], shape: &[usize], label: &str) -> Result<Self> {
        let len: usize = shape.iter().product();
        if len != data.len() {
            return Err(Error::shape(format!("{label}: {} values for shape {shape:?}", data.len())));
        }
        check_size(ctx, len * 4, label)?;
        let mut padded = data.to_vec();
        padded.resize(len.max(4), 0.0);
        let buffer = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::cast_slice(&padded),
            usage: USAGE,
        });
        ctx.note_allocation(buffer.size());
        Ok(GpuTensor { buffer, shape: shape.to_vec(), len })
    }

    pub fn from_shape3(ctx: &GpuContext, shape: Shape3, label: &str) -> Result<Self> {
        Self::zeros(ctx, &[shape.c, shape.h, shape.w], label)
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Overwrites the start of the tensor with `data` (queued; takes effect at the next submit).
    pub fn upload(&self, ctx: &GpuContext, data: &[f32]) -> Result<()> {
        if data.len() > self.len {
            return Err(Error::shape(format!("upload of {} values into a tensor of {}", data.len(), self.len)));
        }
        ctx.queue.write_buffer(&self.buffer, 0, bytemuck::cast_slice(data));
        Ok(())
    }

    /// Reads the whole tensor back (tests, debugging; never on the per-frame path).
    pub fn download(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
        self.view().download(ctx)
    }

    pub fn view(&self) -> View<'_> {
        View { tensor: self, offset: 0, len: self.len }
    }

    /// Elements `offset..offset + len`.
    pub fn slice(&self, offset: usize, len: usize) -> Result<View<'_>> {
        if offset + len > self.len {
            return Err(Error::shape(format!(
                "view {offset}..{} of a tensor of {} elements {:?}",
                offset + len,
                self.len,
                self.shape
            )));
        }
        Ok(View { tensor: self, offset, len })
    }

    /// Channels `start..start + count` of a [C, H, W] tensor.
    pub fn channels(&self, start: usize, count: usize) -> Result<View<'_>> {
        if self.shape.len() != 3 {
            return Err(Error::shape(format!("channel view of a tensor of shape {:?}", self.shape)));
        }
        let plane = self.shape[1] * self.shape[2];
        self.slice(start * plane, count * plane)
    }
}

fn check_size(ctx: &GpuContext, bytes: usize, label: &str) -> Result<()> {
    if bytes as u64 > ctx.limits.max_storage_buffer_binding_size.min(ctx.limits.max_buffer_size) {
        return Err(Error::Gpu(format!(
            "{label}: {bytes} bytes exceed the adapter's storage binding limit of {} bytes",
            ctx.limits.max_storage_buffer_binding_size
        )));
    }
    Ok(())
}

/// An element range of a tensor: what an op reads or writes.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    pub tensor: &'a GpuTensor,
    pub offset: usize,
    pub len: usize,
}

impl View<'_> {
    /// Checks that `needed` elements fit in this view; names `what` on failure.
    pub fn require(&self, needed: usize, what: &str) -> Result<()> {
        if needed > self.len {
            return Err(Error::shape(format!(
                "{what}: needs {needed} elements but the view holds {} (tensor {:?}, offset {})",
                self.len, self.tensor.shape, self.offset
            )));
        }
        Ok(())
    }

    /// Reads this range back (tests, debugging, the final result bytes).
    pub fn download(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
        let bytes = (self.len * 4) as u64;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("download staging"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ctx.note_allocation(bytes);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(&self.tensor.buffer, (self.offset * 4) as u64, &staging, 0, bytes);
        ctx.queue.submit([encoder.finish()]);
        super::read_mapped(ctx, &staging, bytes)
    }
}

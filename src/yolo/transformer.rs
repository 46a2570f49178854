//! YOLOv5's `TransformerBlock(c, c, 4, n)` (the `m` of a `C3TR`): a learned position
//! embedding (`p + linear(p)`), then `n` `TransformerLayer`s (no LayerNorm): `x = ma(q(x),
//! k(x), v(x)) + x; x = fc2(fc1(x)) + x`, `ma` torch's `nn.MultiheadAttention` with 4 heads.
//!
//! The sequence is the map's `L = h * w` pixels, kept channel-major as the NCHW buffer holds
//! them (`X` `[c, L]`): every linear layer is one GEMM `W X` with the bias per row, and per
//! head `S^T = K_h^T Q_h` (`[L, L]`, `Q_h` scaled by `1 / sqrt(d)` first, as torch does),
//! a softmax down each column, and `O_h = V_h S^T`.

use crate::nn::kernels::{Epilogue, sgemm};
use crate::nn::weights::Scope;
use crate::{Error, Result};

/// The weights of one `TransformerLayer`, each `[c, c]` (`in_proj` split into q, k, v).
struct Layer {
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    /// `ma.in_proj_weight` rows for q, k, v.
    in_q: Vec<f32>,
    in_k: Vec<f32>,
    in_v: Vec<f32>,
    /// `ma.in_proj_bias` thirds.
    in_bq: Vec<f32>,
    in_bk: Vec<f32>,
    in_bv: Vec<f32>,
    out_w: Vec<f32>,
    out_b: Vec<f32>,
    fc1: Vec<f32>,
    fc2: Vec<f32>,
}

/// A `TransformerBlock(c, c, heads, n)`.
pub struct TransformerBlock {
    c: usize,
    heads: usize,
    pos_w: Vec<f32>,
    pos_b: Vec<f32>,
    layers: Vec<Layer>,
}

impl TransformerBlock {
    /// Read the block at scope `s` (`linear.*`, `tr.{j}.*`).
    pub fn load(s: &Scope, c: usize, heads: usize, n: usize) -> Result<TransformerBlock> {
        if heads == 0 || c == 0 || !c.is_multiple_of(heads) {
            return Err(Error::invalid(format!(
                "a transformer of {c} channels cannot be split into {heads} heads"
            )));
        }
        let cc = c * c;
        let mut layers = Vec::with_capacity(n);
        for j in 0..n {
            let t = s.scope(&format!("tr.{j}"));
            let inw = t.get("ma.in_proj_weight", &[3 * c, c])?;
            let inb = t.get("ma.in_proj_bias", &[3 * c])?;
            layers.push(Layer {
                q: t.get("q.weight", &[c, c])?,
                k: t.get("k.weight", &[c, c])?,
                v: t.get("v.weight", &[c, c])?,
                in_q: inw[..cc].to_vec(),
                in_k: inw[cc..2 * cc].to_vec(),
                in_v: inw[2 * cc..].to_vec(),
                in_bq: inb[..c].to_vec(),
                in_bk: inb[c..2 * c].to_vec(),
                in_bv: inb[2 * c..].to_vec(),
                out_w: t.get("ma.out_proj.weight", &[c, c])?,
                out_b: t.get("ma.out_proj.bias", &[c])?,
                fc1: t.get("fc1.weight", &[c, c])?,
                fc2: t.get("fc2.weight", &[c, c])?,
            });
        }
        Ok(TransformerBlock {
            c,
            heads,
            pos_w: s.get("linear.weight", &[c, c])?,
            pos_b: s.get("linear.bias", &[c])?,
            layers,
        })
    }

    pub fn channels(&self) -> usize {
        self.c
    }

    /// Multiply-adds of one pass over `l` pixels: the position embedding, then per layer
    /// nine `c x c` products (q, k, v, their input projections, the output projection, fc1,
    /// fc2) and the attention's two `l x l` ones over all heads.
    pub fn products(&self, l: usize) -> u64 {
        let (c, l) = (self.c as u64, l as u64);
        c * c * l + self.layers.len() as u64 * (9 * c * c * l + 2 * c * l * l)
    }

    /// `dst` `[c, l]` = the block applied to `src` `[c, l]`; `scratch` is reused. An error
    /// (not an abort) when the `l x l` attention scores cannot be allocated (a very large
    /// `--imgsz`).
    pub fn forward(
        &self,
        src: &[f32],
        l: usize,
        dst: &mut [f32],
        scratch: &mut Vec<f32>,
    ) -> Result<()> {
        let c = self.c;
        let n = c * l;
        let d = c / self.heads;
        let need = l
            .checked_mul(l)
            .and_then(|ll| ll.checked_add(7 * n + l * d + 2 * l))
            .filter(|&f| f <= isize::MAX as usize / 4);
        let too_big = || {
            Error::invalid(format!(
                "the transformer's attention over {l} map pixels needs {:.1} GB of scores: use a smaller --imgsz",
                (l as f64).powi(2) * 4e-9
            ))
        };
        let need = need.ok_or_else(too_big)?;
        if need > scratch.len() {
            scratch
                .try_reserve(need - scratch.len())
                .map_err(|_| too_big())?;
        }
        scratch.resize(need, 0.0);
        let (x, rest) = scratch.split_at_mut(n);
        let (t0, rest) = rest.split_at_mut(n);
        let (t1, rest) = rest.split_at_mut(n);
        let (qb, rest) = rest.split_at_mut(n);
        let (kb, rest) = rest.split_at_mut(n);
        let (vb, rest) = rest.split_at_mut(n);
        let (ob, rest) = rest.split_at_mut(n);
        let (st, rest) = rest.split_at_mut(l * l);
        let (kt, rest) = rest.split_at_mut(l * d);
        let (mx, sum) = rest.split_at_mut(l);
        let gemm =
            |w: &[f32], b: &[f32], bias: Option<&[f32]>, out: &mut [f32], res: Option<&[f32]>| {
                let ep = Epilogue {
                    bias,
                    residual: res.map(|r| (r, l)),
                    ..Default::default()
                };
                sgemm(c, l, c, w, c, b, l, out, l, &ep);
            };
        // p + linear(p).
        gemm(&self.pos_w, src, Some(&self.pos_b), x, Some(src));
        for ly in &self.layers {
            // q(x), k(x), v(x), then the attention's input projections.
            gemm(&ly.q, x, None, t0, None);
            gemm(&ly.in_q, t0, Some(&ly.in_bq), qb, None);
            gemm(&ly.k, x, None, t0, None);
            gemm(&ly.in_k, t0, Some(&ly.in_bk), kb, None);
            gemm(&ly.v, x, None, t0, None);
            gemm(&ly.in_v, t0, Some(&ly.in_bv), vb, None);
            let scale = (1.0 / d as f64).sqrt() as f32;
            for v in qb.iter_mut() {
                *v *= scale;
            }
            for h in 0..self.heads {
                let rows = h * d * l..(h + 1) * d * l;
                // K_h^T [l, d].
                let kh = &kb[rows.clone()];
                for t in 0..d {
                    for j in 0..l {
                        kt[j * d + t] = kh[t * l + j];
                    }
                }
                // S^T [j][i] = sum_t k[t][j] q[t][i].
                sgemm(
                    l,
                    l,
                    d,
                    kt,
                    d,
                    &qb[rows.clone()],
                    l,
                    st,
                    l,
                    &Epilogue::default(),
                );
                // Softmax over j (down each column i).
                mx.fill(f32::NEG_INFINITY);
                sum.fill(0.0);
                for row in st.chunks_exact(l) {
                    for (m, &v) in mx.iter_mut().zip(row) {
                        *m = m.max(v);
                    }
                }
                for row in st.chunks_exact_mut(l) {
                    for ((v, &m), s) in row.iter_mut().zip(&*mx).zip(sum.iter_mut()) {
                        *v = (*v - m).exp();
                        *s += *v;
                    }
                }
                for row in st.chunks_exact_mut(l) {
                    for (v, &s) in row.iter_mut().zip(&*sum) {
                        *v /= s;
                    }
                }
                // O_h [d, l] = V_h S^T.
                sgemm(
                    d,
                    l,
                    l,
                    &vb[rows.clone()],
                    l,
                    st,
                    l,
                    &mut ob[rows],
                    l,
                    &Epilogue::default(),
                );
            }
            // x = out_proj(O) + x; x = fc2(fc1(x)) + x.
            gemm(&ly.out_w, ob, Some(&ly.out_b), t1, Some(x));
            gemm(&ly.fc1, t1, None, t0, None);
            gemm(&ly.fc2, t0, None, x, Some(t1));
        }
        dst[..n].copy_from_slice(x);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Attention scores too large to allocate are an error naming `--imgsz`, not an abort
    /// (checked before any buffer is touched).
    #[test]
    fn oversized_attention_is_an_error() {
        let c = 4;
        let t = TransformerBlock {
            c,
            heads: 4,
            pos_w: vec![0.0; c * c],
            pos_b: vec![0.0; c],
            layers: Vec::new(),
        };
        let mut scratch = Vec::new();
        let e = t
            .forward(&[], 1 << 31, &mut [], &mut scratch)
            .unwrap_err()
            .to_string();
        assert!(e.contains("smaller --imgsz"), "{e}");
        assert!(scratch.is_empty());
        // A small map runs: no layers, so p + linear(p) with zero weights is p.
        let src: Vec<f32> = (0..c * 6).map(|i| i as f32).collect();
        let mut dst = vec![0f32; c * 6];
        t.forward(&src, 6, &mut dst, &mut scratch).unwrap();
        assert_eq!(dst, src);
    }
}

//! A two-layer MLP trained with plain SGD on XOR: the whole stack working together.

use mmntp_tensor::{Reduction, Tensor};

#[test]
fn mlp_learns_xor() {
    let x = Tensor::new(vec![0., 0., 0., 1., 1., 0., 1., 1.], &[4, 2]);
    let targets = [0usize, 1, 1, 0];
    let mut w1 = Tensor::randn(&[2, 8], 0.0, 1.0, 7).to_param();
    let mut b1 = Tensor::zeros(&[8]).to_param();
    let mut w2 = Tensor::randn(&[8, 2], 0.0, 0.5, 8).to_param();
    let mut b2 = Tensor::zeros(&[2]).to_param();
    let lr = 0.5;
    let mut loss = f32::INFINITY;
    for _ in 0..2000 {
        let h = x.matmul(&w1).add(&b1).tanh();
        let logits = h.matmul(&w2).add(&b2);
        let l = logits.cross_entropy(&targets, None, Reduction::Mean);
        loss = l.item();
        let g = l.backward();
        drop(l);
        for p in [&mut w1, &mut b1, &mut w2, &mut b2] {
            let gp = g.get(p).expect("every parameter gets a gradient").to_vec();
            p.update_data(|d| d.iter_mut().zip(&gp).for_each(|(v, g)| *v -= lr * g));
        }
        if loss < 0.005 {
            break;
        }
    }
    assert!(loss < 0.01, "XOR loss {loss}");
    let logits = x.matmul(&w1).add(&b1).tanh().matmul(&w2).add(&b2);
    assert_eq!(logits.argmax_last(), vec![0, 1, 1, 0]);
}

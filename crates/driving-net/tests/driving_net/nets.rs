//! Shapes and gradients of every backbone × conditioning; checkpoints; presets.

use candle_core::{DType, Tensor};
use driving_net::{
    BackboneConfig, ConditioningConfig, ConfigReason, ConvSpec, Error, ImageShape, KeyValueForm, Model,
    NetConfig, PilotNetConfig, TransFuserConfig,
};

use crate::common::*;

pub fn tiny_pilotnet() -> BackboneConfig {
    let c = |channels, kernel, stride| ConvSpec {
        channels,
        kernel,
        stride,
    };
    BackboneConfig::PilotNet(PilotNetConfig {
        input: ImageShape::new(3, 12, 20),
        convs: vec![c(4, 3, 2), c(8, 3, 1)],
    })
}

pub fn tiny_transfuser() -> BackboneConfig {
    BackboneConfig::LatentTransFuser(TransFuserConfig {
        image: ImageShape::new(3, 16, 32),
        pos_grid: (16, 16),
        stem_channels: 4,
        stage_channels: vec![4, 8],
        blocks_per_stage: vec![1, 1],
        image_anchors: (1, 2),
        pos_anchors: (1, 1),
        fusion_layers: 1,
        n_heads: 2,
        mlp_ratio: 2,
        out_features: 8,
        block_norm: false,
    })
}

/// [`tiny_transfuser`] with a layer norm after each convolution of its residual blocks.
pub fn tiny_transfuser_normed() -> BackboneConfig {
    match tiny_transfuser() {
        BackboneConfig::LatentTransFuser(t) => BackboneConfig::LatentTransFuser(TransFuserConfig {
            block_norm: true,
            ..t
        }),
        other => other,
    }
}

pub fn tiny_conditionings() -> Vec<(&'static str, ConditioningConfig)> {
    vec![
        ("none", ConditioningConfig::None),
        ("selection", ConditioningConfig::Selection),
        (
            "self-attention",
            ConditioningConfig::SelfAttention {
                n_layers: 1,
                n_heads: 2,
                mlp_ratio: 2,
            },
        ),
        (
            "caca",
            ConditioningConfig::Caca {
                n_blocks: 2,
                n_heads: 2,
                mlp_ratio: 2,
                key_values: KeyValueForm::DistinctTokens { m: 3 },
            },
        ),
    ]
}

pub fn tiny_config(backbone: BackboneConfig, conditioning: ConditioningConfig) -> NetConfig {
    let readout = match backbone {
        BackboneConfig::PilotNet(_) => driving_net::Readout::Flatten,
        BackboneConfig::LatentTransFuser(_) => driving_net::Readout::MeanPool,
    };
    NetConfig {
        backbone,
        conditioning,
        readout,
        head_hidden: vec![256, 128, 64],
    }
}

pub fn images(shape: ImageShape, b: usize, seed: u64) -> Tensor {
    random(&[b, shape.channels, shape.height, shape.width], seed, DType::F32)
}

#[test]
fn every_backbone_and_conditioning_has_the_right_shapes() {
    for backbone in [tiny_pilotnet(), tiny_transfuser(), tiny_transfuser_normed()] {
        let (n_tokens, d) = backbone.token_shape().unwrap();
        for (name, cond) in tiny_conditionings() {
            let model = Model::new(&tiny_config(backbone.clone(), cond), 1).unwrap();
            let x = images(backbone.input(), 3, 2);
            assert_eq!(
                model.net().tokens(&x).unwrap().dims(),
                &[3, n_tokens, d],
                "{name}"
            );
            let y = model.net().forward(&x, &[0, 3, 1]).unwrap();
            assert_eq!(y.dims(), &[3, 1], "{name}");
            assert_eq!(model.predict(&x, &[0, 3, 1]).unwrap().len(), 3);
            // wrong image size, wrong instruction count, instruction out of range
            let bad = images(ImageShape::new(3, 13, 20), 3, 2);
            assert!(model.net().forward(&bad, &[0, 0, 0]).is_err());
            assert!(model.net().forward(&x, &[0, 0]).is_err());
            assert!(model.net().forward(&x, &[0, 0, 4]).is_err());
        }
    }
}

#[test]
pub fn every_variable_of_every_network_gets_a_gradient() {
    for backbone in [tiny_pilotnet(), tiny_transfuser(), tiny_transfuser_normed()] {
        for (name, cond) in tiny_conditionings() {
            let model = Model::new(&tiny_config(backbone.clone(), cond), 3).unwrap();
            let x = images(backbone.input(), 4, 4);
            let y = model.net().forward(&x, &[0, 1, 2, 3]).unwrap();
            let grads = weighted_sum(&y, 5).backward().unwrap();
            let vars = model.params().vars().unwrap();
            assert!(vars.len() > 8);
            for (var_name, var) in vars {
                let g = grads
                    .get(var.as_tensor())
                    .unwrap_or_else(|| panic!("{name}: no gradient for {var_name}"));
                let max = scalar(&g.abs().unwrap().max_all().unwrap());
                assert!(max > 0.0, "{name}: zero gradient for {var_name}");
            }
        }
    }
}

#[test]
fn same_seed_same_weights_and_names_are_stable() {
    let cfg = tiny_config(tiny_transfuser(), ConditioningConfig::caca());
    let cfg = NetConfig {
        conditioning: tiny_conditionings()[3].1.clone(),
        ..cfg
    };
    let a = Model::new(&cfg, 7).unwrap().params().tensors().unwrap();
    let b = Model::new(&cfg, 7).unwrap().params().tensors().unwrap();
    let c = Model::new(&cfg, 8).unwrap().params().tensors().unwrap();
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, t) in &a {
        assert_eq!(flat(t), flat(&b[k]), "{k}");
    }
    assert!(a.iter().any(|(k, t)| flat(t) != flat(&c[k])));
    for name in [
        "backbone.image.stem.weight",
        "backbone.pos.stages.1.0.shortcut.weight",
        "backbone.fusion.0.layers.0.attn.q.weight",
        "backbone.image_proj.weight",
        "conditioning.instruction.weight",
        "conditioning.blocks.1.norm_kv.weight",
        "head.fc3.bias",
    ] {
        assert!(a.contains_key(name), "{name} missing from {:?}", a.keys());
    }
}

#[test]
fn checkpoint_round_trip_is_bit_identical() {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("driving-net-roundtrip");
    for backbone in [tiny_pilotnet(), tiny_transfuser()] {
        let cfg = tiny_config(backbone.clone(), tiny_conditionings()[3].1.clone());
        let model = Model::new(&cfg, 11).unwrap();
        let path = dir.join("model.safetensors");
        model.save(&path).unwrap();
        let loaded = Model::load(&path).unwrap();
        assert_eq!(loaded.config(), model.config());
        let (a, b) = (
            model.params().tensors().unwrap(),
            loaded.params().tensors().unwrap(),
        );
        assert_eq!(a.len(), b.len());
        for (k, t) in &a {
            let (x, y) = (
                t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                b[k].flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            );
            assert!(x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()), "{k}");
        }
        let x = images(backbone.input(), 2, 12);
        assert_eq!(
            model.predict(&x, &[1, 2]).unwrap(),
            loaded.predict(&x, &[1, 2]).unwrap()
        );
        // the file is plain safetensors with PyTorch-style metadata
        let bytes = std::fs::read(&path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(meta.metadata().as_ref().unwrap()["format"], "pt");
        assert!(
            st.tensors()
                .iter()
                .all(|(_, v)| v.dtype() == safetensors::Dtype::F32)
        );
    }
    assert!(Model::load(&dir.join("missing.safetensors")).is_err());
}

#[test]
fn presets_are_consistent() {
    for cfg in [
        NetConfig::pilotnet_cpu(ConditioningConfig::caca()),
        NetConfig::pilotnet_paper(ConditioningConfig::selection()),
        NetConfig::pilotnet_bench(),
        NetConfig::transfuser_cpu(ConditioningConfig::self_attention()),
        NetConfig::transfuser_paper(ConditioningConfig::caca_paper_literal()),
    ] {
        assert!(cfg.backbone.token_shape().is_ok(), "{cfg:?}");
    }
    assert_eq!(
        BackboneConfig::PilotNet(PilotNetConfig::bojarski_2016())
            .token_shape()
            .unwrap(),
        (18, 64)
    );
    assert_eq!(
        BackboneConfig::PilotNet(PilotNetConfig::cpu())
            .token_shape()
            .unwrap(),
        (25, 64)
    );
    assert_eq!(
        BackboneConfig::LatentTransFuser(TransFuserConfig::paper())
            .token_shape()
            .unwrap(),
        (110 + 64, 512)
    );
    assert_eq!(
        BackboneConfig::LatentTransFuser(TransFuserConfig::cpu())
            .token_shape()
            .unwrap(),
        (16 + 4, 128)
    );
    let mut bad = TransFuserConfig::cpu();
    bad.image_anchors = (3, 8);
    let err = bad.validate().unwrap_err();
    assert!(
        matches!(
            err,
            Error::Config {
                field: "image_anchors",
                reason: ConfigReason::AnchorMismatch {
                    stage: 0,
                    anchors: (3, 8),
                    ..
                }
            }
        ),
        "{err:?}"
    );
    let mut odd = TransFuserConfig::cpu();
    odd.n_heads = 3;
    assert!(matches!(
        odd.validate(),
        Err(Error::Config {
            field: "stage_channels",
            reason: ConfigReason::NotMultiple {
                of: "n_heads",
                of_value: 3,
                ..
            }
        })
    ));
    let mut short = TransFuserConfig::cpu();
    short.blocks_per_stage.pop();
    assert!(matches!(
        short.validate(),
        Err(Error::Config {
            field: "blocks_per_stage",
            reason: ConfigReason::LengthMismatch { .. }
        })
    ));
}

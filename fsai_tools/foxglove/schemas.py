"""Foxglove's protobuf schemas (``foxglove.<Message>``) as the foxglove-sdk 0.30.3 carries
them: each a serialized ``FileDescriptorSet``, base64 here, so the export writes them without
importing the SDK. ``python -m fsai_tools.foxglove.schemas`` prints this table again from the
installed SDK; tests/test_foxglove.py checks that it is the SDK's."""

from __future__ import annotations

import base64

NAMES = ('CameraCalibration', 'CompressedImage', 'FrameTransforms', 'ImageAnnotations',
         'PointCloud', 'PosesInFrame', 'RawImage', 'SceneUpdate')

_DATA = {
    'CameraCalibration': (
        'Cv8BCh9nb29nbGUvcHJvdG9idWYvdGltZXN0YW1wLnByb3RvEg9nb29nbGUucHJvdG9idWYiOwoJVGltZXN0YW1w'
        'EhgKB3NlY29uZHMYASABKANSB3NlY29uZHMSFAoFbmFub3MYAiABKAVSBW5hbm9zQoUBChNjb20uZ29vZ2xlLnBy'
        'b3RvYnVmQg5UaW1lc3RhbXBQcm90b1ABWjJnb29nbGUuZ29sYW5nLm9yZy9wcm90b2J1Zi90eXBlcy9rbm93bi90'
        'aW1lc3RhbXBwYvgBAaICA0dQQqoCHkdvb2dsZS5Qcm90b2J1Zi5XZWxsS25vd25UeXBlc2IGcHJvdG8zCtECCiBm'
        'b3hnbG92ZS9DYW1lcmFDYWxpYnJhdGlvbi5wcm90bxIIZm94Z2xvdmUaH2dvb2dsZS9wcm90b2J1Zi90aW1lc3Rh'
        'bXAucHJvdG8i+QEKEUNhbWVyYUNhbGlicmF0aW9uEjgKCXRpbWVzdGFtcBgBIAEoCzIaLmdvb2dsZS5wcm90b2J1'
        'Zi5UaW1lc3RhbXBSCXRpbWVzdGFtcBIZCghmcmFtZV9pZBgJIAEoCVIHZnJhbWVJZBIUCgV3aWR0aBgCIAEoB1IF'
        'd2lkdGgSFgoGaGVpZ2h0GAMgASgHUgZoZWlnaHQSKQoQZGlzdG9ydGlvbl9tb2RlbBgEIAEoCVIPZGlzdG9ydGlv'
        'bk1vZGVsEgwKAUQYBSADKAFSAUQSDAoBSxgGIAMoAVIBSxIMCgFSGAcgAygBUgFSEgwKAVAYCCADKAFSAVBiBnBy'
        'b3RvMw=='
    ),
    'CompressedImage': (
        'Cv8BCh9nb29nbGUvcHJvdG9idWYvdGltZXN0YW1wLnByb3RvEg9nb29nbGUucHJvdG9idWYiOwoJVGltZXN0YW1w'
        'EhgKB3NlY29uZHMYASABKANSB3NlY29uZHMSFAoFbmFub3MYAiABKAVSBW5hbm9zQoUBChNjb20uZ29vZ2xlLnBy'
        'b3RvYnVmQg5UaW1lc3RhbXBQcm90b1ABWjJnb29nbGUuZ29sYW5nLm9yZy9wcm90b2J1Zi90eXBlcy9rbm93bi90'
        'aW1lc3RhbXBwYvgBAaICA0dQQqoCHkdvb2dsZS5Qcm90b2J1Zi5XZWxsS25vd25UeXBlc2IGcHJvdG8zCugBCh5m'
        'b3hnbG92ZS9Db21wcmVzc2VkSW1hZ2UucHJvdG8SCGZveGdsb3ZlGh9nb29nbGUvcHJvdG9idWYvdGltZXN0YW1w'
        'LnByb3RvIpIBCg9Db21wcmVzc2VkSW1hZ2USOAoJdGltZXN0YW1wGAEgASgLMhouZ29vZ2xlLnByb3RvYnVmLlRp'
        'bWVzdGFtcFIJdGltZXN0YW1wEhkKCGZyYW1lX2lkGAQgASgJUgdmcmFtZUlkEhIKBGRhdGEYAiABKAxSBGRhdGES'
        'FgoGZm9ybWF0GAMgASgJUgZmb3JtYXRiBnByb3RvMw=='
    ),
    'FrameTransforms': (
        'CnMKGWZveGdsb3ZlL1F1YXRlcm5pb24ucHJvdG8SCGZveGdsb3ZlIkQKClF1YXRlcm5pb24SDAoBeBgBIAEoAVIB'
        'eBIMCgF5GAIgASgBUgF5EgwKAXoYAyABKAFSAXoSDAoBdxgEIAEoAVIBd2IGcHJvdG8zCl8KFmZveGdsb3ZlL1Zl'
        'Y3RvcjMucHJvdG8SCGZveGdsb3ZlIjMKB1ZlY3RvcjMSDAoBeBgBIAEoAVIBeBIMCgF5GAIgASgBUgF5EgwKAXoY'
        'AyABKAFSAXpiBnByb3RvMwr/AQofZ29vZ2xlL3Byb3RvYnVmL3RpbWVzdGFtcC5wcm90bxIPZ29vZ2xlLnByb3Rv'
        'YnVmIjsKCVRpbWVzdGFtcBIYCgdzZWNvbmRzGAEgASgDUgdzZWNvbmRzEhQKBW5hbm9zGAIgASgFUgVuYW5vc0KF'
        'AQoTY29tLmdvb2dsZS5wcm90b2J1ZkIOVGltZXN0YW1wUHJvdG9QAVoyZ29vZ2xlLmdvbGFuZy5vcmcvcHJvdG9i'
        'dWYvdHlwZXMva25vd24vdGltZXN0YW1wcGL4AQGiAgNHUEKqAh5Hb29nbGUuUHJvdG9idWYuV2VsbEtub3duVHlw'
        'ZXNiBnByb3RvMwqHAwodZm94Z2xvdmUvRnJhbWVUcmFuc2Zvcm0ucHJvdG8SCGZveGdsb3ZlGhlmb3hnbG92ZS9R'
        'dWF0ZXJuaW9uLnByb3RvGhZmb3hnbG92ZS9WZWN0b3IzLnByb3RvGh9nb29nbGUvcHJvdG9idWYvdGltZXN0YW1w'
        'LnByb3RvIv8BCg5GcmFtZVRyYW5zZm9ybRI4Cgl0aW1lc3RhbXAYASABKAsyGi5nb29nbGUucHJvdG9idWYuVGlt'
        'ZXN0YW1wUgl0aW1lc3RhbXASJgoPcGFyZW50X2ZyYW1lX2lkGAIgASgJUg1wYXJlbnRGcmFtZUlkEiQKDmNoaWxk'
        'X2ZyYW1lX2lkGAMgASgJUgxjaGlsZEZyYW1lSWQSMwoLdHJhbnNsYXRpb24YBCABKAsyES5mb3hnbG92ZS5WZWN0'
        'b3IzUgt0cmFuc2xhdGlvbhIwCghyb3RhdGlvbhgFIAEoCzIULmZveGdsb3ZlLlF1YXRlcm5pb25SCHJvdGF0aW9u'
        'YgZwcm90bzMKngEKHmZveGdsb3ZlL0ZyYW1lVHJhbnNmb3Jtcy5wcm90bxIIZm94Z2xvdmUaHWZveGdsb3ZlL0Zy'
        'YW1lVHJhbnNmb3JtLnByb3RvIksKD0ZyYW1lVHJhbnNmb3JtcxI4Cgp0cmFuc2Zvcm1zGAEgAygLMhguZm94Z2xv'
        'dmUuRnJhbWVUcmFuc2Zvcm1SCnRyYW5zZm9ybXNiBnByb3RvMw=='
    ),
    'ImageAnnotations': (
        'CmkKFGZveGdsb3ZlL0NvbG9yLnByb3RvEghmb3hnbG92ZSI/CgVDb2xvchIMCgFyGAEgASgBUgFyEgwKAWcYAiAB'
        'KAFSAWcSDAoBYhgDIAEoAVIBYhIMCgFhGAQgASgBUgFhYgZwcm90bzMKZwobZm94Z2xvdmUvS2V5VmFsdWVQYWly'
        'LnByb3RvEghmb3hnbG92ZSI2CgxLZXlWYWx1ZVBhaXISEAoDa2V5GAEgASgJUgNrZXkSFAoFdmFsdWUYAiABKAlS'
        'BXZhbHVlYgZwcm90bzMKTwoVZm94Z2xvdmUvUG9pbnQyLnByb3RvEghmb3hnbG92ZSIkCgZQb2ludDISDAoBeBgB'
        'IAEoAVIBeBIMCgF5GAIgASgBUgF5YgZwcm90bzMK/wEKH2dvb2dsZS9wcm90b2J1Zi90aW1lc3RhbXAucHJvdG8S'
        'D2dvb2dsZS5wcm90b2J1ZiI7CglUaW1lc3RhbXASGAoHc2Vjb25kcxgBIAEoA1IHc2Vjb25kcxIUCgVuYW5vcxgC'
        'IAEoBVIFbmFub3NChQEKE2NvbS5nb29nbGUucHJvdG9idWZCDlRpbWVzdGFtcFByb3RvUAFaMmdvb2dsZS5nb2xh'
        'bmcub3JnL3Byb3RvYnVmL3R5cGVzL2tub3duL3RpbWVzdGFtcHBi+AEBogIDR1BCqgIeR29vZ2xlLlByb3RvYnVm'
        'LldlbGxLbm93blR5cGVzYgZwcm90bzMK7wMKH2ZveGdsb3ZlL0NpcmNsZUFubm90YXRpb24ucHJvdG8SCGZveGds'
        'b3ZlGhRmb3hnbG92ZS9Db2xvci5wcm90bxobZm94Z2xvdmUvS2V5VmFsdWVQYWlyLnByb3RvGhVmb3hnbG92ZS9Q'
        'b2ludDIucHJvdG8aH2dvb2dsZS9wcm90b2J1Zi90aW1lc3RhbXAucHJvdG8izgIKEENpcmNsZUFubm90YXRpb24S'
        'OAoJdGltZXN0YW1wGAEgASgLMhouZ29vZ2xlLnByb3RvYnVmLlRpbWVzdGFtcFIJdGltZXN0YW1wEiwKCHBvc2l0'
        'aW9uGAIgASgLMhAuZm94Z2xvdmUuUG9pbnQyUghwb3NpdGlvbhIaCghkaWFtZXRlchgDIAEoAVIIZGlhbWV0ZXIS'
        'HAoJdGhpY2tuZXNzGAQgASgBUgl0aGlja25lc3MSLgoKZmlsbF9jb2xvchgFIAEoCzIPLmZveGdsb3ZlLkNvbG9y'
        'UglmaWxsQ29sb3ISNAoNb3V0bGluZV9jb2xvchgGIAEoCzIPLmZveGdsb3ZlLkNvbG9yUgxvdXRsaW5lQ29sb3IS'
        'MgoIbWV0YWRhdGEYByADKAsyFi5mb3hnbG92ZS5LZXlWYWx1ZVBhaXJSCG1ldGFkYXRhYgZwcm90bzMKiwUKH2Zv'
        'eGdsb3ZlL1BvaW50c0Fubm90YXRpb24ucHJvdG8SCGZveGdsb3ZlGhRmb3hnbG92ZS9Db2xvci5wcm90bxobZm94'
        'Z2xvdmUvS2V5VmFsdWVQYWlyLnByb3RvGhVmb3hnbG92ZS9Qb2ludDIucHJvdG8aH2dvb2dsZS9wcm90b2J1Zi90'
        'aW1lc3RhbXAucHJvdG8i6gMKEFBvaW50c0Fubm90YXRpb24SOAoJdGltZXN0YW1wGAEgASgLMhouZ29vZ2xlLnBy'
        'b3RvYnVmLlRpbWVzdGFtcFIJdGltZXN0YW1wEjMKBHR5cGUYAiABKA4yHy5mb3hnbG92ZS5Qb2ludHNBbm5vdGF0'
        'aW9uLlR5cGVSBHR5cGUSKAoGcG9pbnRzGAMgAygLMhAuZm94Z2xvdmUuUG9pbnQyUgZwb2ludHMSNAoNb3V0bGlu'
        'ZV9jb2xvchgEIAEoCzIPLmZveGdsb3ZlLkNvbG9yUgxvdXRsaW5lQ29sb3ISNgoOb3V0bGluZV9jb2xvcnMYBSAD'
        'KAsyDy5mb3hnbG92ZS5Db2xvclINb3V0bGluZUNvbG9ycxIuCgpmaWxsX2NvbG9yGAYgASgLMg8uZm94Z2xvdmUu'
        'Q29sb3JSCWZpbGxDb2xvchIcCgl0aGlja25lc3MYByABKAFSCXRoaWNrbmVzcxIyCghtZXRhZGF0YRgIIAMoCzIW'
        'LmZveGdsb3ZlLktleVZhbHVlUGFpclIIbWV0YWRhdGEiTQoEVHlwZRILCgdVTktOT1dOEAASCgoGUE9JTlRTEAES'
        'DQoJTElORV9MT09QEAISDgoKTElORV9TVFJJUBADEg0KCUxJTkVfTElTVBAEYgZwcm90bzMK6AMKHWZveGdsb3Zl'
        'L1RleHRBbm5vdGF0aW9uLnByb3RvEghmb3hnbG92ZRoUZm94Z2xvdmUvQ29sb3IucHJvdG8aG2ZveGdsb3ZlL0tl'
        'eVZhbHVlUGFpci5wcm90bxoVZm94Z2xvdmUvUG9pbnQyLnByb3RvGh9nb29nbGUvcHJvdG9idWYvdGltZXN0YW1w'
        'LnByb3RvIskCCg5UZXh0QW5ub3RhdGlvbhI4Cgl0aW1lc3RhbXAYASABKAsyGi5nb29nbGUucHJvdG9idWYuVGlt'
        'ZXN0YW1wUgl0aW1lc3RhbXASLAoIcG9zaXRpb24YAiABKAsyEC5mb3hnbG92ZS5Qb2ludDJSCHBvc2l0aW9uEhIK'
        'BHRleHQYAyABKAlSBHRleHQSGwoJZm9udF9zaXplGAQgASgBUghmb250U2l6ZRIuCgp0ZXh0X2NvbG9yGAUgASgL'
        'Mg8uZm94Z2xvdmUuQ29sb3JSCXRleHRDb2xvchI6ChBiYWNrZ3JvdW5kX2NvbG9yGAYgASgLMg8uZm94Z2xvdmUu'
        'Q29sb3JSD2JhY2tncm91bmRDb2xvchIyCghtZXRhZGF0YRgHIAMoCzIWLmZveGdsb3ZlLktleVZhbHVlUGFpclII'
        'bWV0YWRhdGFiBnByb3RvMwqCBAofZm94Z2xvdmUvSW1hZ2VBbm5vdGF0aW9ucy5wcm90bxIIZm94Z2xvdmUaH2Zv'
        'eGdsb3ZlL0NpcmNsZUFubm90YXRpb24ucHJvdG8aG2ZveGdsb3ZlL0tleVZhbHVlUGFpci5wcm90bxofZm94Z2xv'
        'dmUvUG9pbnRzQW5ub3RhdGlvbi5wcm90bxodZm94Z2xvdmUvVGV4dEFubm90YXRpb24ucHJvdG8aH2dvb2dsZS9w'
        'cm90b2J1Zi90aW1lc3RhbXAucHJvdG8irQIKEEltYWdlQW5ub3RhdGlvbnMSPQoJdGltZXN0YW1wGAUgASgLMhou'
        'Z29vZ2xlLnByb3RvYnVmLlRpbWVzdGFtcEgAUgl0aW1lc3RhbXCIAQESNAoHY2lyY2xlcxgBIAMoCzIaLmZveGds'
        'b3ZlLkNpcmNsZUFubm90YXRpb25SB2NpcmNsZXMSMgoGcG9pbnRzGAIgAygLMhouZm94Z2xvdmUuUG9pbnRzQW5u'
        'b3RhdGlvblIGcG9pbnRzEi4KBXRleHRzGAMgAygLMhguZm94Z2xvdmUuVGV4dEFubm90YXRpb25SBXRleHRzEjIK'
        'CG1ldGFkYXRhGAQgAygLMhYuZm94Z2xvdmUuS2V5VmFsdWVQYWlyUghtZXRhZGF0YUIMCgpfdGltZXN0YW1wYgZw'
        'cm90bzM='
    ),
    'PointCloud': (
        'Cq8CCiFmb3hnbG92ZS9QYWNrZWRFbGVtZW50RmllbGQucHJvdG8SCGZveGdsb3ZlIvcBChJQYWNrZWRFbGVtZW50'
        'RmllbGQSEgoEbmFtZRgBIAEoCVIEbmFtZRIWCgZvZmZzZXQYAiABKAdSBm9mZnNldBI8CgR0eXBlGAMgASgOMigu'
        'Zm94Z2xvdmUuUGFja2VkRWxlbWVudEZpZWxkLk51bWVyaWNUeXBlUgR0eXBlIncKC051bWVyaWNUeXBlEgsKB1VO'
        'S05PV04QABIJCgVVSU5UOBABEggKBElOVDgQAhIKCgZVSU5UMTYQAxIJCgVJTlQxNhAEEgoKBlVJTlQzMhAFEgkK'
        'BUlOVDMyEAYSCwoHRkxPQVQzMhAHEgsKB0ZMT0FUNjQQCGIGcHJvdG8zCnMKGWZveGdsb3ZlL1F1YXRlcm5pb24u'
        'cHJvdG8SCGZveGdsb3ZlIkQKClF1YXRlcm5pb24SDAoBeBgBIAEoAVIBeBIMCgF5GAIgASgBUgF5EgwKAXoYAyAB'
        'KAFSAXoSDAoBdxgEIAEoAVIBd2IGcHJvdG8zCl8KFmZveGdsb3ZlL1ZlY3RvcjMucHJvdG8SCGZveGdsb3ZlIjMK'
        'B1ZlY3RvcjMSDAoBeBgBIAEoAVIBeBIMCgF5GAIgASgBUgF5EgwKAXoYAyABKAFSAXpiBnByb3RvMwrJAQoTZm94'
        'Z2xvdmUvUG9zZS5wcm90bxIIZm94Z2xvdmUaGWZveGdsb3ZlL1F1YXRlcm5pb24ucHJvdG8aFmZveGdsb3ZlL1Zl'
        'Y3RvcjMucHJvdG8ibQoEUG9zZRItCghwb3NpdGlvbhgBIAEoCzIRLmZveGdsb3ZlLlZlY3RvcjNSCHBvc2l0aW9u'
        'EjYKC29yaWVudGF0aW9uGAIgASgLMhQuZm94Z2xvdmUuUXVhdGVybmlvblILb3JpZW50YXRpb25iBnByb3RvMwr/'
        'AQofZ29vZ2xlL3Byb3RvYnVmL3RpbWVzdGFtcC5wcm90bxIPZ29vZ2xlLnByb3RvYnVmIjsKCVRpbWVzdGFtcBIY'
        'CgdzZWNvbmRzGAEgASgDUgdzZWNvbmRzEhQKBW5hbm9zGAIgASgFUgVuYW5vc0KFAQoTY29tLmdvb2dsZS5wcm90'
        'b2J1ZkIOVGltZXN0YW1wUHJvdG9QAVoyZ29vZ2xlLmdvbGFuZy5vcmcvcHJvdG9idWYvdHlwZXMva25vd24vdGlt'
        'ZXN0YW1wcGL4AQGiAgNHUEKqAh5Hb29nbGUuUHJvdG9idWYuV2VsbEtub3duVHlwZXNiBnByb3RvMwr7AgoZZm94'
        'Z2xvdmUvUG9pbnRDbG91ZC5wcm90bxIIZm94Z2xvdmUaIWZveGdsb3ZlL1BhY2tlZEVsZW1lbnRGaWVsZC5wcm90'
        'bxoTZm94Z2xvdmUvUG9zZS5wcm90bxofZ29vZ2xlL3Byb3RvYnVmL3RpbWVzdGFtcC5wcm90byLyAQoKUG9pbnRD'
        'bG91ZBI4Cgl0aW1lc3RhbXAYASABKAsyGi5nb29nbGUucHJvdG9idWYuVGltZXN0YW1wUgl0aW1lc3RhbXASGQoI'
        'ZnJhbWVfaWQYAiABKAlSB2ZyYW1lSWQSIgoEcG9zZRgDIAEoCzIOLmZveGdsb3ZlLlBvc2VSBHBvc2USIQoMcG9p'
        'bnRfc3RyaWRlGAQgASgHUgtwb2ludFN0cmlkZRI0CgZmaWVsZHMYBSADKAsyHC5mb3hnbG92ZS5QYWNrZWRFbGVt'
        'ZW50RmllbGRSBmZpZWxkcxISCgRkYXRhGAYgASgMUgRkYXRhYgZwcm90bzM='
    ),
    'PosesInFrame': (
        'CnMKGWZveGdsb3ZlL1F1YXRlcm5pb24ucHJvdG8SCGZveGdsb3ZlIkQKClF1YXRlcm5pb24SDAoBeBgBIAEoAVIB'
        'eBIMCgF5GAIgASgBUgF5EgwKAXoYAyABKAFSAXoSDAoBdxgEIAEoAVIBd2IGcHJvdG8zCl8KFmZveGdsb3ZlL1Zl'
        'Y3RvcjMucHJvdG8SCGZveGdsb3ZlIjMKB1ZlY3RvcjMSDAoBeBgBIAEoAVIBeBIMCgF5GAIgASgBUgF5EgwKAXoY'
        'AyABKAFSAXpiBnByb3RvMwrJAQoTZm94Z2xvdmUvUG9zZS5wcm90bxIIZm94Z2xvdmUaGWZveGdsb3ZlL1F1YXRl'
        'cm5pb24ucHJvdG8aFmZveGdsb3ZlL1ZlY3RvcjMucHJvdG8ibQoEUG9zZRItCghwb3NpdGlvbhgBIAEoCzIRLmZv'
        'eGdsb3ZlLlZlY3RvcjNSCHBvc2l0aW9uEjYKC29yaWVudGF0aW9uGAIgASgLMhQuZm94Z2xvdmUuUXVhdGVybmlv'
        'blILb3JpZW50YXRpb25iBnByb3RvMwr/AQofZ29vZ2xlL3Byb3RvYnVmL3RpbWVzdGFtcC5wcm90bxIPZ29vZ2xl'
        'LnByb3RvYnVmIjsKCVRpbWVzdGFtcBIYCgdzZWNvbmRzGAEgASgDUgdzZWNvbmRzEhQKBW5hbm9zGAIgASgFUgVu'
        'YW5vc0KFAQoTY29tLmdvb2dsZS5wcm90b2J1ZkIOVGltZXN0YW1wUHJvdG9QAVoyZ29vZ2xlLmdvbGFuZy5vcmcv'
        'cHJvdG9idWYvdHlwZXMva25vd24vdGltZXN0YW1wcGL4AQGiAgNHUEKqAh5Hb29nbGUuUHJvdG9idWYuV2VsbEtu'
        'b3duVHlwZXNiBnByb3RvMwrxAQobZm94Z2xvdmUvUG9zZXNJbkZyYW1lLnByb3RvEghmb3hnbG92ZRoTZm94Z2xv'
        'dmUvUG9zZS5wcm90bxofZ29vZ2xlL3Byb3RvYnVmL3RpbWVzdGFtcC5wcm90byKJAQoMUG9zZXNJbkZyYW1lEjgK'
        'CXRpbWVzdGFtcBgBIAEoCzIaLmdvb2dsZS5wcm90b2J1Zi5UaW1lc3RhbXBSCXRpbWVzdGFtcBIZCghmcmFtZV9p'
        'ZBgCIAEoCVIHZnJhbWVJZBIkCgVwb3NlcxgDIAMoCzIOLmZveGdsb3ZlLlBvc2VSBXBvc2VzYgZwcm90bzM='
    ),
    'RawImage': (
        'Cv8BCh9nb29nbGUvcHJvdG9idWYvdGltZXN0YW1wLnByb3RvEg9nb29nbGUucHJvdG9idWYiOwoJVGltZXN0YW1w'
        'EhgKB3NlY29uZHMYASABKANSB3NlY29uZHMSFAoFbmFub3MYAiABKAVSBW5hbm9zQoUBChNjb20uZ29vZ2xlLnBy'
        'b3RvYnVmQg5UaW1lc3RhbXBQcm90b1ABWjJnb29nbGUuZ29sYW5nLm9yZy9wcm90b2J1Zi90eXBlcy9rbm93bi90'
        'aW1lc3RhbXBwYvgBAaICA0dQQqoCHkdvb2dsZS5Qcm90b2J1Zi5XZWxsS25vd25UeXBlc2IGcHJvdG8zCqACChdm'
        'b3hnbG92ZS9SYXdJbWFnZS5wcm90bxIIZm94Z2xvdmUaH2dvb2dsZS9wcm90b2J1Zi90aW1lc3RhbXAucHJvdG8i'
        '0QEKCFJhd0ltYWdlEjgKCXRpbWVzdGFtcBgBIAEoCzIaLmdvb2dsZS5wcm90b2J1Zi5UaW1lc3RhbXBSCXRpbWVz'
        'dGFtcBIZCghmcmFtZV9pZBgHIAEoCVIHZnJhbWVJZBIUCgV3aWR0aBgCIAEoB1IFd2lkdGgSFgoGaGVpZ2h0GAMg'
        'ASgHUgZoZWlnaHQSGgoIZW5jb2RpbmcYBCABKAlSCGVuY29kaW5nEhIKBHN0ZXAYBSABKAdSBHN0ZXASEgoEZGF0'
        'YRgGIAEoDFIEZGF0YWIGcHJvdG8z'
    ),
    'SceneUpdate': (
        'CmkKFGZveGdsb3ZlL0NvbG9yLnByb3RvEghmb3hnbG92ZSI/CgVDb2xvchIMCgFyGAEgASgBUgFyEgwKAWcYAiAB'
        'KAFSAWcSDAoBYhgDIAEoAVIBYhIMCgFhGAQgASgBUgFhYgZwcm90bzMKcwoZZm94Z2xvdmUvUXVhdGVybmlvbi5w'
        'cm90bxIIZm94Z2xvdmUiRAoKUXVhdGVybmlvbhIMCgF4GAEgASgBUgF4EgwKAXkYAiABKAFSAXkSDAoBehgDIAEo'
        'AVIBehIMCgF3GAQgASgBUgF3YgZwcm90bzMKXwoWZm94Z2xvdmUvVmVjdG9yMy5wcm90bxIIZm94Z2xvdmUiMwoH'
        'VmVjdG9yMxIMCgF4GAEgASgBUgF4EgwKAXkYAiABKAFSAXkSDAoBehgDIAEoAVIBemIGcHJvdG8zCskBChNmb3hn'
        'bG92ZS9Qb3NlLnByb3RvEghmb3hnbG92ZRoZZm94Z2xvdmUvUXVhdGVybmlvbi5wcm90bxoWZm94Z2xvdmUvVmVj'
        'dG9yMy5wcm90byJtCgRQb3NlEi0KCHBvc2l0aW9uGAEgASgLMhEuZm94Z2xvdmUuVmVjdG9yM1IIcG9zaXRpb24S'
        'NgoLb3JpZW50YXRpb24YAiABKAsyFC5mb3hnbG92ZS5RdWF0ZXJuaW9uUgtvcmllbnRhdGlvbmIGcHJvdG8zCsoC'
        'Ch1mb3hnbG92ZS9BcnJvd1ByaW1pdGl2ZS5wcm90bxIIZm94Z2xvdmUaFGZveGdsb3ZlL0NvbG9yLnByb3RvGhNm'
        'b3hnbG92ZS9Qb3NlLnByb3RvIusBCg5BcnJvd1ByaW1pdGl2ZRIiCgRwb3NlGAEgASgLMg4uZm94Z2xvdmUuUG9z'
        'ZVIEcG9zZRIhCgxzaGFmdF9sZW5ndGgYAiABKAFSC3NoYWZ0TGVuZ3RoEiUKDnNoYWZ0X2RpYW1ldGVyGAMgASgB'
        'Ug1zaGFmdERpYW1ldGVyEh8KC2hlYWRfbGVuZ3RoGAQgASgBUgpoZWFkTGVuZ3RoEiMKDWhlYWRfZGlhbWV0ZXIY'
        'BSABKAFSDGhlYWREaWFtZXRlchIlCgVjb2xvchgGIAEoCzIPLmZveGdsb3ZlLkNvbG9yUgVjb2xvcmIGcHJvdG8z'
        'CvcBChxmb3hnbG92ZS9DdWJlUHJpbWl0aXZlLnByb3RvEghmb3hnbG92ZRoUZm94Z2xvdmUvQ29sb3IucHJvdG8a'
        'E2ZveGdsb3ZlL1Bvc2UucHJvdG8aFmZveGdsb3ZlL1ZlY3RvcjMucHJvdG8igQEKDUN1YmVQcmltaXRpdmUSIgoE'
        'cG9zZRgBIAEoCzIOLmZveGdsb3ZlLlBvc2VSBHBvc2USJQoEc2l6ZRgCIAEoCzIRLmZveGdsb3ZlLlZlY3RvcjNS'
        'BHNpemUSJQoFY29sb3IYAyABKAsyDy5mb3hnbG92ZS5Db2xvclIFY29sb3JiBnByb3RvMwq/AgogZm94Z2xvdmUv'
        'Q3lsaW5kZXJQcmltaXRpdmUucHJvdG8SCGZveGdsb3ZlGhRmb3hnbG92ZS9Db2xvci5wcm90bxoTZm94Z2xvdmUv'
        'UG9zZS5wcm90bxoWZm94Z2xvdmUvVmVjdG9yMy5wcm90byLFAQoRQ3lsaW5kZXJQcmltaXRpdmUSIgoEcG9zZRgB'
        'IAEoCzIOLmZveGdsb3ZlLlBvc2VSBHBvc2USJQoEc2l6ZRgCIAEoCzIRLmZveGdsb3ZlLlZlY3RvcjNSBHNpemUS'
        'IQoMYm90dG9tX3NjYWxlGAMgASgBUgtib3R0b21TY2FsZRIbCgl0b3Bfc2NhbGUYBCABKAFSCHRvcFNjYWxlEiUK'
        'BWNvbG9yGAUgASgLMg8uZm94Z2xvdmUuQ29sb3JSBWNvbG9yYgZwcm90bzMKZwobZm94Z2xvdmUvS2V5VmFsdWVQ'
        'YWlyLnByb3RvEghmb3hnbG92ZSI2CgxLZXlWYWx1ZVBhaXISEAoDa2V5GAEgASgJUgNrZXkSFAoFdmFsdWUYAiAB'
        'KAlSBXZhbHVlYgZwcm90bzMKXQoVZm94Z2xvdmUvUG9pbnQzLnByb3RvEghmb3hnbG92ZSIyCgZQb2ludDMSDAoB'
        'eBgBIAEoAVIBeBIMCgF5GAIgASgBUgF5EgwKAXoYAyABKAFSAXpiBnByb3RvMwrrAwocZm94Z2xvdmUvTGluZVBy'
        'aW1pdGl2ZS5wcm90bxIIZm94Z2xvdmUaFGZveGdsb3ZlL0NvbG9yLnByb3RvGhVmb3hnbG92ZS9Qb2ludDMucHJv'
        'dG8aE2ZveGdsb3ZlL1Bvc2UucHJvdG8i9gIKDUxpbmVQcmltaXRpdmUSMAoEdHlwZRgBIAEoDjIcLmZveGdsb3Zl'
        'LkxpbmVQcmltaXRpdmUuVHlwZVIEdHlwZRIiCgRwb3NlGAIgASgLMg4uZm94Z2xvdmUuUG9zZVIEcG9zZRIcCgl0'
        'aGlja25lc3MYAyABKAFSCXRoaWNrbmVzcxInCg9zY2FsZV9pbnZhcmlhbnQYBCABKAhSDnNjYWxlSW52YXJpYW50'
        'EigKBnBvaW50cxgFIAMoCzIQLmZveGdsb3ZlLlBvaW50M1IGcG9pbnRzEiUKBWNvbG9yGAYgASgLMg8uZm94Z2xv'
        'dmUuQ29sb3JSBWNvbG9yEicKBmNvbG9ycxgHIAMoCzIPLmZveGdsb3ZlLkNvbG9yUgZjb2xvcnMSGAoHaW5kaWNl'
        'cxgIIAMoB1IHaW5kaWNlcyI0CgRUeXBlEg4KCkxJTkVfU1RSSVAQABINCglMSU5FX0xPT1AQARINCglMSU5FX0xJ'
        'U1QQAmIGcHJvdG8zCucCCh1mb3hnbG92ZS9Nb2RlbFByaW1pdGl2ZS5wcm90bxIIZm94Z2xvdmUaFGZveGdsb3Zl'
        'L0NvbG9yLnByb3RvGhNmb3hnbG92ZS9Qb3NlLnByb3RvGhZmb3hnbG92ZS9WZWN0b3IzLnByb3RvIvABCg5Nb2Rl'
        'bFByaW1pdGl2ZRIiCgRwb3NlGAEgASgLMg4uZm94Z2xvdmUuUG9zZVIEcG9zZRInCgVzY2FsZRgCIAEoCzIRLmZv'
        'eGdsb3ZlLlZlY3RvcjNSBXNjYWxlEiUKBWNvbG9yGAMgASgLMg8uZm94Z2xvdmUuQ29sb3JSBWNvbG9yEiUKDm92'
        'ZXJyaWRlX2NvbG9yGAQgASgIUg1vdmVycmlkZUNvbG9yEhAKA3VybBgFIAEoCVIDdXJsEh0KCm1lZGlhX3R5cGUY'
        'BiABKAlSCW1lZGlhVHlwZRISCgRkYXRhGAcgASgMUgRkYXRhYgZwcm90bzMK+wEKHmZveGdsb3ZlL1NwaGVyZVBy'
        'aW1pdGl2ZS5wcm90bxIIZm94Z2xvdmUaFGZveGdsb3ZlL0NvbG9yLnByb3RvGhNmb3hnbG92ZS9Qb3NlLnByb3Rv'
        'GhZmb3hnbG92ZS9WZWN0b3IzLnByb3RvIoMBCg9TcGhlcmVQcmltaXRpdmUSIgoEcG9zZRgBIAEoCzIOLmZveGds'
        'b3ZlLlBvc2VSBHBvc2USJQoEc2l6ZRgCIAEoCzIRLmZveGdsb3ZlLlZlY3RvcjNSBHNpemUSJQoFY29sb3IYAyAB'
        'KAsyDy5mb3hnbG92ZS5Db2xvclIFY29sb3JiBnByb3RvMwqwAgocZm94Z2xvdmUvVGV4dFByaW1pdGl2ZS5wcm90'
        'bxIIZm94Z2xvdmUaFGZveGdsb3ZlL0NvbG9yLnByb3RvGhNmb3hnbG92ZS9Qb3NlLnByb3RvItIBCg1UZXh0UHJp'
        'bWl0aXZlEiIKBHBvc2UYASABKAsyDi5mb3hnbG92ZS5Qb3NlUgRwb3NlEhwKCWJpbGxib2FyZBgCIAEoCFIJYmls'
        'bGJvYXJkEhsKCWZvbnRfc2l6ZRgDIAEoAVIIZm9udFNpemUSJwoPc2NhbGVfaW52YXJpYW50GAQgASgIUg5zY2Fs'
        'ZUludmFyaWFudBIlCgVjb2xvchgFIAEoCzIPLmZveGdsb3ZlLkNvbG9yUgVjb2xvchISCgR0ZXh0GAYgASgJUgR0'
        'ZXh0YgZwcm90bzMKzAIKJGZveGdsb3ZlL1RyaWFuZ2xlTGlzdFByaW1pdGl2ZS5wcm90bxIIZm94Z2xvdmUaFGZv'
        'eGdsb3ZlL0NvbG9yLnByb3RvGhVmb3hnbG92ZS9Qb2ludDMucHJvdG8aE2ZveGdsb3ZlL1Bvc2UucHJvdG8izwEK'
        'FVRyaWFuZ2xlTGlzdFByaW1pdGl2ZRIiCgRwb3NlGAEgASgLMg4uZm94Z2xvdmUuUG9zZVIEcG9zZRIoCgZwb2lu'
        'dHMYAiADKAsyEC5mb3hnbG92ZS5Qb2ludDNSBnBvaW50cxIlCgVjb2xvchgDIAEoCzIPLmZveGdsb3ZlLkNvbG9y'
        'UgVjb2xvchInCgZjb2xvcnMYBCADKAsyDy5mb3hnbG92ZS5Db2xvclIGY29sb3JzEhgKB2luZGljZXMYBSADKAdS'
        'B2luZGljZXNiBnByb3RvMwr7AQoeZ29vZ2xlL3Byb3RvYnVmL2R1cmF0aW9uLnByb3RvEg9nb29nbGUucHJvdG9i'
        'dWYiOgoIRHVyYXRpb24SGAoHc2Vjb25kcxgBIAEoA1IHc2Vjb25kcxIUCgVuYW5vcxgCIAEoBVIFbmFub3NCgwEK'
        'E2NvbS5nb29nbGUucHJvdG9idWZCDUR1cmF0aW9uUHJvdG9QAVoxZ29vZ2xlLmdvbGFuZy5vcmcvcHJvdG9idWYv'
        'dHlwZXMva25vd24vZHVyYXRpb25wYvgBAaICA0dQQqoCHkdvb2dsZS5Qcm90b2J1Zi5XZWxsS25vd25UeXBlc2IG'
        'cHJvdG8zCv8BCh9nb29nbGUvcHJvdG9idWYvdGltZXN0YW1wLnByb3RvEg9nb29nbGUucHJvdG9idWYiOwoJVGlt'
        'ZXN0YW1wEhgKB3NlY29uZHMYASABKANSB3NlY29uZHMSFAoFbmFub3MYAiABKAVSBW5hbm9zQoUBChNjb20uZ29v'
        'Z2xlLnByb3RvYnVmQg5UaW1lc3RhbXBQcm90b1ABWjJnb29nbGUuZ29sYW5nLm9yZy9wcm90b2J1Zi90eXBlcy9r'
        'bm93bi90aW1lc3RhbXBwYvgBAaICA0dQQqoCHkdvb2dsZS5Qcm90b2J1Zi5XZWxsS25vd25UeXBlc2IGcHJvdG8z'
        'Cq8IChpmb3hnbG92ZS9TY2VuZUVudGl0eS5wcm90bxIIZm94Z2xvdmUaHWZveGdsb3ZlL0Fycm93UHJpbWl0aXZl'
        'LnByb3RvGhxmb3hnbG92ZS9DdWJlUHJpbWl0aXZlLnByb3RvGiBmb3hnbG92ZS9DeWxpbmRlclByaW1pdGl2ZS5w'
        'cm90bxobZm94Z2xvdmUvS2V5VmFsdWVQYWlyLnByb3RvGhxmb3hnbG92ZS9MaW5lUHJpbWl0aXZlLnByb3RvGh1m'
        'b3hnbG92ZS9Nb2RlbFByaW1pdGl2ZS5wcm90bxoeZm94Z2xvdmUvU3BoZXJlUHJpbWl0aXZlLnByb3RvGhxmb3hn'
        'bG92ZS9UZXh0UHJpbWl0aXZlLnByb3RvGiRmb3hnbG92ZS9UcmlhbmdsZUxpc3RQcmltaXRpdmUucHJvdG8aHmdv'
        'b2dsZS9wcm90b2J1Zi9kdXJhdGlvbi5wcm90bxofZ29vZ2xlL3Byb3RvYnVmL3RpbWVzdGFtcC5wcm90byKgBQoL'
        'U2NlbmVFbnRpdHkSOAoJdGltZXN0YW1wGAEgASgLMhouZ29vZ2xlLnByb3RvYnVmLlRpbWVzdGFtcFIJdGltZXN0'
        'YW1wEhkKCGZyYW1lX2lkGAIgASgJUgdmcmFtZUlkEg4KAmlkGAMgASgJUgJpZBI1CghsaWZldGltZRgEIAEoCzIZ'
        'Lmdvb2dsZS5wcm90b2J1Zi5EdXJhdGlvblIIbGlmZXRpbWUSIQoMZnJhbWVfbG9ja2VkGAUgASgIUgtmcmFtZUxv'
        'Y2tlZBIyCghtZXRhZGF0YRgGIAMoCzIWLmZveGdsb3ZlLktleVZhbHVlUGFpclIIbWV0YWRhdGESMAoGYXJyb3dz'
        'GAcgAygLMhguZm94Z2xvdmUuQXJyb3dQcmltaXRpdmVSBmFycm93cxItCgVjdWJlcxgIIAMoCzIXLmZveGdsb3Zl'
        'LkN1YmVQcmltaXRpdmVSBWN1YmVzEjMKB3NwaGVyZXMYCSADKAsyGS5mb3hnbG92ZS5TcGhlcmVQcmltaXRpdmVS'
        'B3NwaGVyZXMSOQoJY3lsaW5kZXJzGAogAygLMhsuZm94Z2xvdmUuQ3lsaW5kZXJQcmltaXRpdmVSCWN5bGluZGVy'
        'cxItCgVsaW5lcxgLIAMoCzIXLmZveGdsb3ZlLkxpbmVQcmltaXRpdmVSBWxpbmVzEj0KCXRyaWFuZ2xlcxgMIAMo'
        'CzIfLmZveGdsb3ZlLlRyaWFuZ2xlTGlzdFByaW1pdGl2ZVIJdHJpYW5nbGVzEi0KBXRleHRzGA0gAygLMhcuZm94'
        'Z2xvdmUuVGV4dFByaW1pdGl2ZVIFdGV4dHMSMAoGbW9kZWxzGA4gAygLMhguZm94Z2xvdmUuTW9kZWxQcmltaXRp'
        'dmVSBm1vZGVsc2IGcHJvdG8zCpMCCiJmb3hnbG92ZS9TY2VuZUVudGl0eURlbGV0aW9uLnByb3RvEghmb3hnbG92'
        'ZRofZ29vZ2xlL3Byb3RvYnVmL3RpbWVzdGFtcC5wcm90byK5AQoTU2NlbmVFbnRpdHlEZWxldGlvbhI4Cgl0aW1l'
        'c3RhbXAYASABKAsyGi5nb29nbGUucHJvdG9idWYuVGltZXN0YW1wUgl0aW1lc3RhbXASNgoEdHlwZRgCIAEoDjIi'
        'LmZveGdsb3ZlLlNjZW5lRW50aXR5RGVsZXRpb24uVHlwZVIEdHlwZRIOCgJpZBgDIAEoCVICaWQiIAoEVHlwZRIP'
        'CgtNQVRDSElOR19JRBAAEgcKA0FMTBABYgZwcm90bzMK7QEKGmZveGdsb3ZlL1NjZW5lVXBkYXRlLnByb3RvEghm'
        'b3hnbG92ZRoaZm94Z2xvdmUvU2NlbmVFbnRpdHkucHJvdG8aImZveGdsb3ZlL1NjZW5lRW50aXR5RGVsZXRpb24u'
        'cHJvdG8ifQoLU2NlbmVVcGRhdGUSOwoJZGVsZXRpb25zGAEgAygLMh0uZm94Z2xvdmUuU2NlbmVFbnRpdHlEZWxl'
        'dGlvblIJZGVsZXRpb25zEjEKCGVudGl0aWVzGAIgAygLMhUuZm94Z2xvdmUuU2NlbmVFbnRpdHlSCGVudGl0aWVz'
        'YgZwcm90bzM='
    ),
}


def schema(name: str) -> bytes:
    """The descriptor set of ``foxglove.<name>``."""
    return base64.b64decode(_DATA[name])


def from_sdk(name: str) -> bytes:
    """The descriptor set the installed foxglove-sdk writes for ``foxglove.<name>``."""
    import foxglove
    import foxglove.channels as fc

    channel = getattr(fc, f'{name}Channel')(f'/schema/{name}', context=foxglove.Context())
    return bytes(channel.schema().data)


def _table() -> str:
    lines = ['_DATA = {']
    for name in NAMES:
        text = base64.b64encode(from_sdk(name)).decode()
        lines.append(f"    '{name}': (")
        lines += [f"        '{text[i:i + 88]}'" for i in range(0, len(text), 88)]
        lines.append('    ),')
    return '\n'.join([*lines, '}'])


if __name__ == '__main__':
    print(_table())

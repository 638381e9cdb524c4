<?xml version="1.0" encoding="utf-8"?>
<!-- Scene (b): a glossy gold teapot (GGX roughconductor, alpha 0.25) next to a
     diffuse sphere on a ground plane, under the order-7 band-limited
     environment env_bl7 (sharper key light + cool fill; SH coefficients in
     assets/env_bl7_sh.npy, world z-up convention of mi_shprod.sh).
     World is z-up; the envmap has the identity to_world on purpose (see
     mi_shprod/scenegen/envmaps.py). Regenerate assets: python -m mi_shprod.scenegen -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="resx" value="256"/>
    <default name="resy" value="192"/>
    <default name="integrator" value="shprt"/>
    <default name="envmap" value="assets/env_bl7.exr"/>
    <!-- the envmap is painted in world axes (z up, identity to_world): `python -m mi_shprod relight`
         turns it about world z (its default is the envmap's own up axis, local +y) -->
    <default name="relight_axis" value="0, 0, 1"/>
    <!-- shprt-only properties (Mitsuba ignores unused defaults; mi_shprod.validate.prt_integrator
         reads every "shprt_<property>" default): the glossy teapot gets a high BRDF order, the
         diffuse sphere order 3 (paper Fig. 1(a)) -->
    <default name="shprt_brdf_orders" value="teapot:11, sphere:3"/>

    <integrator type="$integrator"/>

    <sensor type="perspective" id="camera">
        <float name="fov" value="38"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0.45, -4.8, 2.2" target="0.4, 0, 0.35" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resx"/>
            <integer name="height" value="$resy"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="envmap" id="envmap">
        <string name="filename" value="$envmap"/>
    </emitter>

    <shape type="ply" id="teapot">
        <string name="filename" value="assets/teapot.ply"/>
        <transform name="to_world">
            <scale value="0.28"/>
            <rotate z="1" angle="-25"/>
            <translate x="-0.35" y="0.15"/>
        </transform>
        <bsdf type="roughconductor">
            <string name="material" value="Au"/>
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>

    <shape type="ply" id="sphere">
        <string name="filename" value="assets/sphere.ply"/>
        <transform name="to_world">
            <scale value="0.42"/>
            <translate x="1.25" y="-0.45" z="0.42"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.7, 0.3, 0.25"/>
        </bsdf>
    </shape>

    <shape type="ply" id="plane">
        <string name="filename" value="assets/plane.ply"/>
        <transform name="to_world">
            <scale value="4"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.6, 0.6, 0.6"/>
        </bsdf>
    </shape>
</scene>
